"""The plan checker used on LLM replies."""

from __future__ import annotations

from funcanon.decompose.validate import plan_problems
from funcanon.schemas import AVOStep


def s(i: int, a: str, actor: str, obj: str) -> AVOStep:
    return AVOStep(step=i, action=a, actor=actor, object=obj)  # type: ignore[arg-type]


def test_valid_plan() -> None:
    assert plan_problems([s(1, "grasp", "robot gripper", "kettle"), s(2, "pour", "kettle", "cup"),
                          s(3, "pour", "kettle", "bowl"), s(4, "push", "robot gripper", "box")]) == []


def test_each_rule_is_checked() -> None:
    assert "no steps" in plan_problems([])[0]
    assert "grasp it first" in plan_problems([s(1, "pour", "kettle", "cup")])[0]
    assert "numbered" in plan_problems([s(2, "grasp", "robot gripper", "kettle")])[0]
    assert "must be 'robot gripper'" in plan_problems([s(1, "grasp", "hand", "kettle")])[0]
    assert "already in the gripper" in plan_problems(
        [s(1, "grasp", "robot gripper", "cup"), s(2, "grasp", "robot gripper", "cup")])[0]
    assert "must be an object held" in plan_problems([s(1, "place", "robot gripper", "cup")])[0]
    # the gripper is empty after place
    assert "grasp it first" in plan_problems([s(1, "grasp", "robot gripper", "cup"), s(2, "place", "cup", "sink"),
                                              s(3, "place", "cup", "shelf")])[0]
