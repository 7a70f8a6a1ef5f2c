"""The policy in closed loop in the sim, with the project's default checkpoint, and `funcanon eval`'s refusals."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from funcanon.cli import DEFAULT_CKPT
from funcanon.policy.executor import from_rot6d, run_policy_episode
from funcanon.policy.train import load_policy

CLI = str(Path(sys.executable).with_name("funcanon"))


@pytest.fixture(scope="module")
def model():  # type: ignore[no-untyped-def]
    return load_policy(DEFAULT_CKPT)


def test_default_policy_puts_the_can_in_the_bowl(model) -> None:  # type: ignore[no-untyped-def]
    r = run_policy_episode(model, "put_in", "pose", seed=0)
    assert r.success and r.subtask_success == [True, True] and r.failure is None, r
    assert [s["action"] for s in r.steps] == ["grasp", "place"] and all(s["chunks"] >= 1 for s in r.steps)


def test_a_failed_episode_says_why(model) -> None:  # type: ignore[no-untyped-def]
    r = run_policy_episode(model, "put_in", "pose", seed=0, step_limit_s=0.5)
    assert not r.success and r.failure is not None and "limit" in r.failure


def test_monolithic_runs_the_task_as_one_step(model) -> None:  # type: ignore[no-untyped-def]
    r = run_policy_episode(model, "put_in", "pose", seed=0, monolithic=True, step_limit_s=2.0)
    assert [s["action"] for s in r.steps] == ["place"] and len(r.subtask_success) == 2


def test_rot6d_poses_are_made_orthonormal() -> None:
    m = from_rot6d(np.array([[0.1, 0.2, 0.3, 2.0, 0.0, 0.0, 0.3, 1.0, 0.0]]))[0]
    assert np.allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3)) and np.isclose(np.linalg.det(m[:3, :3]), 1.0)


@pytest.mark.parametrize(("args", "needle"), [
    (["--task", "juggle"], "unknown task"), (["--task", "pour", "--level", "galaxy"], "unknown level"),
    (["--task", "pour", "--tracker", "sonar"], "unknown tracker"),
    (["--task", "pour", "--ckpt", "/nonexistent/model.pt"], "no checkpoint"),
])
def test_eval_refuses_bad_input_in_one_line(args: list[str], needle: str) -> None:
    p = subprocess.run([CLI, "eval", *args, "--episodes", "1", "--seeds", "1"], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 2 and needle in p.stderr and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
