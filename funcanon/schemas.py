"""Pydantic models shared by the library, the CLI and the services."""

from __future__ import annotations

from typing import Literal

from pydantic import AliasChoices, BaseModel, ConfigDict, Field

Verb = Literal["grasp", "place", "insert", "pour", "water", "stack", "lift", "push"]
VERBS: tuple[str, ...] = ("grasp", "place", "insert", "pour", "water", "stack", "lift", "push")
GRIPPER = "robot gripper"
RELEASE_AFTER = ("place", "insert", "stack")  # the verbs whose step ends by letting go (a grasp ends closed)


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


class Pose(BaseModel):
    """A rigid pose: position in metres, orientation as a quaternion in scipy's (x, y, z, w) order."""

    model_config = ConfigDict(extra="forbid")

    position: list[float] = Field(min_length=3, max_length=3)
    quat_xyzw: list[float] = Field(min_length=4, max_length=4)


class Region(BaseModel):
    """A candidate region of the part-aware proposal, and whether recognition accepted it."""

    id: int
    n_points: int
    centroid: list[float]
    functional: bool
    part: str | None = None  # the part a rules classifier recognised it as
    reason: str | None = None  # why it was not accepted


class FunctionalFrame(BaseModel):
    """The functional frame of an object for (action, role): DESIGN.md's v_o, yaw and frame.

    Points and the frame are in the coordinates of the input file. The frame's pose is `pose` in Python and "frame"
    in JSON (the aligner's and the CLI's contract).
    """

    model_config = ConfigDict(serialize_by_alias=True)

    mesh_sha256: str
    action: str
    role: str
    category: str | None = None
    mode: str = "functional"
    features: str = "geometric"
    classifier: str = "rules"
    part: str | None = None  # what served: handle, body, spout, opening, ...
    found: bool = True  # a part that serves (action, role) was recognised; if not, the frame is the footprint's
    confidence: float = Field(1.0, ge=0.0, le=1.0)  # how sure recognition is of that part
    fallback: str | None = None  # the part stood in for the first choice (a body where no handle), or "footprint"
    regions: list[Region]
    functional_point: list[float]
    yaw: float
    symmetric: bool
    heading_from: str | None = None  # "functional_point", or the asymmetric part the heading came from
    pose: Pose = Field(validation_alias=AliasChoices("pose", "frame"), serialization_alias="frame")
