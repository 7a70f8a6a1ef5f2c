"""Demonstration segmentation: cut a demonstration into AVO steps from gripper events and contacts — the
demonstration half of the paper's decomposition function."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from funcanon.demonstration import Demonstration
from funcanon.schemas import GRIPPER, AVOStep

TASK_VERBS = {"put_in": "place", "pour": "pour", "water": "water", "insert": "insert", "stack": "stack"}


@dataclass
class Segment:
    step: AVOStep
    start: int  # first frame
    end: int  # last frame (inclusive)


def segment(demo: Demonstration, verb: str | None = None) -> list[Segment]:
    """grasp(robot gripper, X) from the start until X is held; then VERB(X, Y) until X is released (or the end),
    Y being the object X is nearest to at that moment. The verb comes from the task unless given."""
    verb = verb or TASK_VERBS.get(demo.task)
    if verb is None:
        raise ValueError(f"no verb known for task '{demo.task}': pass verb=")
    segments: list[Segment] = []
    held, n, k = demo.held, len(demo), 0
    while k < n:
        while k < n and not held[k]:
            k += 1
        if k == n:
            break
        obj = held[k]
        grasp_start = segments[-1].end + 1 if segments else 0
        segments.append(Segment(AVOStep(step=len(segments) + 1, action="grasp", actor=GRIPPER, object=obj),
                                grasp_start, k))
        act_start = k
        while k < n and held[k] == obj:
            k += 1
        target = _nearest(demo, obj, k - 1)
        if target is not None:
            step = AVOStep(step=len(segments) + 1, action=verb, actor=obj, object=target)  # type: ignore[arg-type]
            segments.append(Segment(step, act_start, k - 1))
    return segments


def _nearest(demo: Demonstration, obj: str, frame: int) -> str | None:
    """The other object nearest (in the horizontal plane) to `obj` at `frame`."""
    p = demo.object_poses(obj)[frame][:2]
    others = [(float(np.linalg.norm(demo.object_poses(o)[frame][:2] - p)), o) for o in demo.objects if o != obj]
    return min(others)[1] if others else None
