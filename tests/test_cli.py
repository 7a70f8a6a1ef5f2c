"""The `funcanon` console script: JSON on stdout, exit 2 and one line on stderr for bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

CLI = str(Path(sys.executable).parent / "funcanon")


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([CLI, *args], capture_output=True, text=True, timeout=120)


def test_decompose_prints_the_plan() -> None:
    p = run("decompose", "pour water from the teapot into the cup")
    assert p.returncode == 0, p.stderr
    plan = json.loads(p.stdout)
    assert plan["task"] == "pour water from the teapot into the cup"
    assert [s["action"] for s in plan["steps"]] == ["grasp", "pour"]


def test_decompose_with_scene() -> None:
    p = run("decompose", "pour water from the kettle into the mug", "--scene", "teapot, cup")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["steps"][1] == {"step": 2, "action": "pour", "actor": "teapot", "object": "cup"}


@pytest.mark.parametrize(
    "args",
    [("decompose", ""), ("decompose", "hello there"), ("decompose", "pick up the cup", "--backend", "magic"),
     ("decompose", "pick up the banana", "--scene", "cup,bowl")],
)
def test_bad_input_exits_2_with_one_line(args: tuple[str, ...]) -> None:
    p = run(*args)
    assert p.returncode == 2
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in p.stderr
    assert p.stdout == ""


def test_demo_runs() -> None:
    p = run("demo")
    assert p.returncode == 0, p.stderr
    assert "grasp(robot gripper, teapot)" in p.stdout
