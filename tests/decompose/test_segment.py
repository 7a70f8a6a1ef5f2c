"""Demonstration segmentation on hand-made demonstrations (no simulator)."""

from __future__ import annotations

import numpy as np
import pytest

from funcanon.decompose.segment import segment
from funcanon.demonstration import Demonstration


def _demo(task: str, held: list[str]) -> Demonstration:
    n = len(held)
    pose = lambda x, y: np.array([x, y, 0.0, 0.0, 0.0, 0.0, 1.0])  # noqa: E731
    return Demonstration(task=task, hz=10.0, times=[0.1 * k for k in range(n)], ee=[pose(0, 0)] * n,
                         gripper=[0.08] * n, held=held,
                         objects={"kettle": [pose(0.0, 0.0)] * n, "cup": [pose(0.1, 0.0)] * n,
                                  "bowl": [pose(0.5, 0.5)] * n},
                         scene={k: {"category": k, "mesh_sha256": "0" * 64} for k in ("kettle", "cup", "bowl")})


def test_pour_keeps_holding_to_the_end() -> None:
    steps = segment(_demo("pour", [""] * 5 + ["kettle"] * 10))
    assert [(s.step.action, s.step.actor, s.step.object, s.start, s.end) for s in steps] == [
        ("grasp", "robot gripper", "kettle", 0, 5), ("pour", "kettle", "cup", 5, 14)]


def test_two_grasps_make_four_steps() -> None:
    held = [""] * 3 + ["kettle"] * 4 + [""] * 2 + ["cup"] * 3 + [""]
    steps = segment(_demo("put_in", held))
    assert [s.step.action for s in steps] == ["grasp", "place", "grasp", "place"]
    assert [s.step.step for s in steps] == [1, 2, 3, 4]


def test_unknown_task_needs_a_verb() -> None:
    with pytest.raises(ValueError, match="no verb known"):
        segment(_demo("juggle", ["kettle"] * 3))
    assert segment(_demo("juggle", ["kettle"] * 3), verb="lift")[1].step.action == "lift"
