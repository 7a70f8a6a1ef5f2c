"""Checks that a plan obeys the gripper rules of the decomposition contract (used on LLM replies)."""

from __future__ import annotations

from funcanon.schemas import GRIPPER, RELEASE_AFTER, AVOStep

ACTING_VERBS = frozenset(("place", "insert", "pour", "water", "stack", "lift", "push"))


def plan_problems(steps: list[AVOStep]) -> list[str]:
    """Every way `steps` breaks the rules; an empty list means the plan is valid."""
    problems: list[str] = []
    if not steps:
        return ["the plan has no steps"]
    held: str | None = None
    for i, s in enumerate(steps, start=1):
        where = f"step {i} ({s.action}({s.actor}, {s.object}))"
        if s.step != i:
            problems.append(f"{where}: steps must be numbered 1, 2, ... (found {s.step})")
        if s.action == "grasp":
            if s.actor != GRIPPER:
                problems.append(f"{where}: the actor of grasp must be '{GRIPPER}'")
            elif held == s.object:
                problems.append(f"{where}: '{s.object}' is already in the gripper; do not grasp it again")
            held = s.object
            continue
        if s.actor == GRIPPER:
            if s.action != "push":
                problems.append(f"{where}: the actor of {s.action} must be an object held by the gripper")
        elif s.actor != held:
            problems.append(f"{where}: '{s.actor}' acts but is not in the gripper: grasp it first")
        if s.action in RELEASE_AFTER:
            held = None
    return problems
