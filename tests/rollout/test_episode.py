"""An episode in process (funcanon.rollout.episode, .world): the policy in closed loop in the sim, with the
project's default checkpoint, and `funcanon eval`'s refusals."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from funcanon.geometry import from_rot6d, matrix
from funcanon.policy.compiled import frozen_policy
from funcanon.policy.config import DEFAULT_CKPT, PolicyConfig
from funcanon.policy.model import Observation
from funcanon.robot.control import EMPTY_GRIP_M, StepObserver
from funcanon.rollout.episode import run_policy_episode
from funcanon.rollout.world import WorldBody
from funcanon.sim.tasks import build_world, sample_scene

CLI = str(Path(sys.executable).with_name("funcanon"))


@pytest.fixture(scope="module")
def model():  # type: ignore[no-untyped-def]
    return frozen_policy(DEFAULT_CKPT)  # as `funcanon eval` and the tables sample it


def test_default_policy_puts_the_can_in_the_bowl(model) -> None:  # type: ignore[no-untyped-def]
    r = run_policy_episode(model, "put_in", "pose", seed=0, grasp_attempts=2)
    assert r.success and r.subtask_success == [True, True] and r.failure is None, r
    assert [s["action"] for s in r.steps] == ["grasp", "place"] and all(s["chunks"] >= 1 for s in r.steps)
    assert [s["attempts"] for s in r.steps] == [1, 1]  # a grasp that holds is not run again


def test_a_failed_episode_says_why(model) -> None:  # type: ignore[no-untyped-def]
    r = run_policy_episode(model, "put_in", "pose", seed=0, step_limit_s=0.5)
    assert not r.success and r.failure is not None and "limit" in r.failure


def test_categories_name_the_scene_as_the_sim_service_does(model) -> None:  # type: ignore[no-untyped-def]
    # the stack's pour: a kettle and a cup, which the pose level's scene (a mug and a bowl) does not hold
    r = run_policy_episode(model, "pour", "pose", seed=5, categories={"actor": "kettle", "target": "cup"},
                           step_limit_s=0.5)
    assert r.instances == {"actor": ("kettle", 0), "target": ("cup", 0)}
    assert [(s["action"], s["object"]) for s in r.steps] == [("grasp", "kettle")] and "limit" in str(r.failure)


def test_a_scene_given_is_run_instead_of_a_draw(model) -> None:  # type: ignore[no-untyped-def]
    # a data set's episode rerun on its own scene (bench/stack_scene.py --data): a kettle and a cup
    scene = sample_scene("pour", "category", "train", np.random.default_rng(3), {"actor": "kettle", "target": "cup"})
    r = run_policy_episode(model, "pour", "category", seed=11, split="train", scene=scene, step_limit_s=0.5)
    assert r.instances == {role: (o.category, o.seed) for role, o in scene.objects.items()}
    assert [(s["action"], s["object"]) for s in r.steps] == [("grasp", "kettle")]


def test_monolithic_runs_the_task_as_one_step(model) -> None:  # type: ignore[no-untyped-def]
    r = run_policy_episode(model, "put_in", "pose", seed=0, monolithic=True, step_limit_s=2.0)
    assert [s["action"] for s in r.steps] == ["place"] and len(r.subtask_success) == 2


class GraspsWhereItIs(torch.nn.Module):
    """A stand-in policy that closes the gripper at once, wherever the hand is: every chunk holds the last observed
    pose with the gripper closed and the step done (a grasp that closes on nothing, above the table)."""

    def __init__(self) -> None:
        super().__init__()
        self.config = PolicyConfig()
        self.anchor = torch.nn.Parameter(torch.zeros(1))

    def sample(self, obs: Observation, generator: torch.Generator | None = None) -> torch.Tensor:
        last = obs.poses[:, -1:, :].expand(-1, self.config.horizon, -1)
        return torch.cat([last, torch.ones(*last.shape[:2], 2)], dim=-1)


def test_a_grasp_that_closes_on_nothing_backs_off_and_runs_again() -> None:
    policy = GraspsWhereItIs()
    once = run_policy_episode(policy, "put_in", "pose", seed=0)  # type: ignore[arg-type]
    twice = run_policy_episode(policy, "put_in", "pose", seed=0, grasp_attempts=2)  # type: ignore[arg-type]
    assert [s["attempts"] for s in once.steps] == [1] and "did not hold" in str(once.failure)
    assert [s["attempts"] for s in twice.steps] == [2] and "did not hold" in str(twice.failure)
    assert (once.regrasps, twice.regrasps) == (0, 1)
    assert twice.steps[0]["seconds"] > once.steps[0]["seconds"]  # type: ignore[operator]


def test_back_off_opens_and_returns_to_where_the_step_began() -> None:
    scene = sample_scene("put_in", "pose", "test", np.random.default_rng(0))
    with build_world(scene, 0, np.random.default_rng(0)) as world:
        begin = matrix(*world.ee_pose())
        can = scene.objects["object"].category
        body = WorldBody(world, None)  # type: ignore[arg-type]
        world.move_to(begin[:3, 3] + [0.05, 0.0, -0.1])
        body.grip(True)
        assert world.gripper_opening() < EMPTY_GRIP_M and body.grasped(can) is None  # closed on nothing
        body.back_off(begin)
        assert np.linalg.norm(world.ee_pose()[0] - begin[:3, 3]) < 0.01 and not world.gripper_closed
        assert world.gripper_opening() > EMPTY_GRIP_M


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


@pytest.fixture(scope="module")
def users_kettle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from funcanon.objects import make_object

    path = tmp_path_factory.mktemp("user") / "my_kettle.obj"
    make_object("kettle", 3).mesh.export(path)  # a bare mesh: no part labels travel with it
    return path


def test_eval_runs_with_a_users_kettle(users_kettle: Path) -> None:
    p = subprocess.run([CLI, "eval", "--task", "pour", "--episodes", "1", "--seeds", "1", "--actor-mesh",
                        str(users_kettle), "--actor-category", "kettle", "--json"], capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["episodes"] == 1 and len(out["subtask_success_rate"]) == 2
    assert 0.0 <= out["success_rate_mean"] <= 1.0


@pytest.mark.parametrize(("extra", "needle"), [
    (["--actor-mesh", "/nonexistent/kettle.obj", "--actor-category", "kettle"], "no such file"),
    (["--actor-mesh", "KETTLE"], "needs --actor-category"),
    (["--actor-category", "kettle"], "needs --actor-mesh"),
    (["--actor-mesh", "KETTLE", "--actor-category", "spaceship"], "unknown category"),
    (["--object-mesh", "KETTLE", "--object-category", "kettle", "--actor-mesh", "KETTLE", "--actor-category",
      "kettle"], "different categories"),
])
def test_eval_refuses_bad_user_meshes(users_kettle: Path, extra: list[str], needle: str) -> None:
    args = [str(users_kettle) if a == "KETTLE" else a for a in extra]
    p = subprocess.run([CLI, "eval", "--task", "pour", "--episodes", "1", "--seeds", "1", *args],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and needle in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_eval_refuses_a_users_vessel_with_no_part_for_a_step(tmp_path: Path) -> None:
    """A bug fixed: a mesh the aligner finds no part on for a step (a cup given to water with: no spout; the
    YCB pitcher's scan) ended the episode in a traceback; now eval says so in one line, exit 2."""
    from funcanon.objects import make_object

    cup = tmp_path / "cup.obj"
    make_object("cup", 2).mesh.export(cup)
    p = subprocess.run([CLI, "eval", "--task", "water", "--episodes", "1", "--seeds", "1", "--actor-mesh", str(cup),
                        "--actor-category", "watering can"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert "serves (water, active)" in p.stderr and "water(watering can" in p.stderr


def test_the_observer_keeps_poses_one_frame_apart_as_the_policy_learnt() -> None:
    """Regression: the history held one pose per chunk (0.8 s apart) where training windows hold consecutive
    frames (0.1 s): the policy saw eight times the speed. Now every carried-out frame is observed."""
    from funcanon.geometry import matrix
    from funcanon.objects import make_object
    from funcanon.rollout.world import Trackers, tracked
    from funcanon.sim.replay import follow
    from funcanon.sim.world import World

    with World(seed=0) as w:
        w.add_object("can", make_object("can", 1), (0.1, 0.1))
        w.step(60)
        observer = StepObserver(tracked(w, Trackers(w, ["can"], "ground_truth", 0.0, 0.0, 0, {}), "can", None),
                                np.eye(4), None, horizon=2)
        calls = []
        start = matrix(*w.ee_pose())
        targets = np.stack([start @ matrix(np.array([0.0, 0.01 * (k + 1), 0.0]), np.array([0.0, 0.0, 0.0, 1.0]))
                            for k in range(8)])
        follow(w, targets, np.zeros(8, bool), on_frame=lambda: (calls.append(1), observer()))
        step = np.linalg.norm(observer.poses()[1, :3] - observer.poses()[0, :3])
    assert len(calls) == 8 and 0.004 < step < 0.02, step  # one frame's 1 cm, not the chunk's 8


def test_the_observer_reads_a_symmetric_frame_as_a_format_6_policy_learnt() -> None:
    """A checkpoint trained on data format 6 reads a can's (symmetric) frame at world heading 0: the gripper's
    pose in it is the same however the can was turned; one of an older format reads it at the can's own yaw."""
    from funcanon.objects import make_object
    from funcanon.rollout.world import Trackers, tracked
    from funcanon.sim.world import World

    seen: dict[tuple[float, bool], np.ndarray] = {}
    for yaw in (0.0, 2.0):
        with World(seed=0) as w:
            w.add_object("can", make_object("can", 1), (0.1, 0.1), yaw=yaw)
            w.step(60)
            trackers = Trackers(w, ["can"], "ground_truth", 0.0, 0.0, 0, {})
            for free in (False, True):
                seen[yaw, free] = StepObserver(tracked(w, trackers, "can", None), np.eye(4), None, 2, free).poses()[-1]
    assert np.allclose(seen[0.0, True], seen[2.0, True], atol=2e-3)
    assert not np.allclose(seen[0.0, False], seen[2.0, False], atol=2e-3)


def test_the_trackers_read_a_noisy_pose_through_the_filter() -> None:
    """5 mm / 3 degrees of tracker noise on a can standing still: the readings the policy gets (the mean of the
    last 10) are off by about a third as much as the raw readings (window 1)."""
    from funcanon.objects import make_object
    from funcanon.rollout.world import Trackers
    from funcanon.sim.world import World, true_pose

    with World(seed=0) as w:
        w.add_object("can", make_object("can", 1), (0.1, 0.1))
        w.step(60)
        true = true_pose(w, "can")
        off = {}
        for window in (1, 10):
            trackers = Trackers(w, ["can"], "ground_truth", 0.005, 3.0, 0, {}, window=window)
            off[window] = np.median([np.linalg.norm(trackers.pose("can")[:3, 3] - true[:3, 3]) for _ in range(60)][10:])
    assert off[10] < 0.5 * off[1], off


def test_eval_refuses_a_closed_vessel_to_pour_from_in_one_line(tmp_path: Path) -> None:
    """Regression: a closed can as the pour's actor reached the world's liquid and ended in a traceback."""
    import trimesh

    can = tmp_path / "closed_can.obj"
    trimesh.creation.cylinder(radius=0.035, height=0.11).export(can)  # a closed cylinder: nothing to pour from
    p = subprocess.run([CLI, "eval", "--task", "pour", "--actor-mesh", str(can), "--actor-category", "can",
                        "--episodes", "1", "--seeds", "1"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 2 and "no open cavity" in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
