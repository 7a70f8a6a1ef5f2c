"""The task-decomposition prompt of the paper (appendix: context, example, output format)."""

from __future__ import annotations

import json

from funcanon.schemas import VERBS

CONTEXT = (
    "Consider you are a 6-DOF robotic arm. I will give you a daily-life task. "
    "Decompose this task into a sequence of core, action-centered steps."
)
EXAMPLE = {
    "task": "pour water",
    "steps": [
        {"step": 1, "action": "grasp", "actor": "robot gripper", "object": "teapot"},
        {"step": 2, "action": "pour", "actor": "teapot", "object": "cup"},
    ],
}
OUTPUT_FORMAT = """{"task": "<task description>",
  "steps": [{
      "step": 1,
      "action": "<primitive action>",
      "actor": "<agent performing the action, e.g., robot gripper or tool>",
      "object": "<object being manipulated or affected>"
    },
    ...]}"""
# what the paper's prompt leaves implicit but this project's plan schema enforces
CONSTRAINTS = (
    f"Use only these primitive actions: {', '.join(VERBS)}. The actor of grasp is \"robot gripper\". "
    "An object that acts (place, insert, pour, water, stack, lift, push) must be grasped first; after place, "
    "insert and stack the gripper is empty, after pour and water it still holds the source. "
    "Name objects by their noun phrase without articles. Reply with the JSON object only."
)


def system_prompt() -> str:
    """Context, example and output format, as in the paper, plus the schema's constraints."""
    return (
        f"Context: {CONTEXT}\nExamples:\n{json.dumps(EXAMPLE, indent=2)}\n"
        f"Output Format:\n{OUTPUT_FORMAT}\n{CONSTRAINTS}"
    )


def user_prompt(instruction: str) -> str:
    return f"Instruction: {instruction}"


def repair_prompt(problems: list[str]) -> str:
    return "That reply is not a valid plan: " + "; ".join(problems) + ". Reply with the corrected JSON object only."
