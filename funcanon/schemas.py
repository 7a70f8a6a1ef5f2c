"""Pydantic models shared by the library, the CLI and the services."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

Verb = Literal["grasp", "place", "insert", "pour", "water", "stack", "lift", "push"]
VERBS: tuple[str, ...] = ("grasp", "place", "insert", "pour", "water", "stack", "lift", "push")
GRIPPER = "robot gripper"


class AVOStep(BaseModel):
    """One action primitive: `actor` does `action` to (or with) `object`."""

    model_config = ConfigDict(extra="forbid")

    step: int = Field(ge=1, description="1-based position in the plan")
    action: Verb
    actor: str = Field(min_length=1)
    object: str = Field(min_length=1)


class Plan(BaseModel):
    """A decomposed instruction, in exactly the JSON of the paper's prompt (plus optional warnings)."""

    model_config = ConfigDict(extra="forbid")

    task: str
    steps: list[AVOStep]
    warnings: list[str] = Field(default_factory=list, description="why a backend fell back, or what was skipped")

    def to_json_dict(self) -> dict[str, object]:
        """The paper's plan JSON; `warnings` appears only when there are any."""
        out = self.model_dump()
        if not out["warnings"]:
            del out["warnings"]
        return out
