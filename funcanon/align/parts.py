"""Point-level part predicates from the surface cues, and which parts serve each (verb, role).

DESIGN.md's table: grasp -> handle, or body where none; place / insert / stack (active) -> base;
place (passive) -> receptacle interior, shelf, or top surface; insert (passive) -> opening; pour (active)
-> spout, or opening; pour / water (passive) -> opening; water (active) -> spout; stack (passive) -> top.
"""

from __future__ import annotations

import numpy as np

from funcanon.align.surface import Surface

RIM_BAND = 0.1  # of the body's height: the opening is the top band of a cavity's wall
BASE_BAND = 0.08
TOP_BAND = 0.05
CAVITY_FLOOR = 0.5  # of the body's height: a container's floor lies below this

# (verb, role) -> parts in order of preference: the first part the object has is used
ROLE_PARTS: dict[tuple[str, str], tuple[str, ...]] = {
    ("grasp", "passive"): ("handle", "body"),
    ("lift", "passive"): ("handle", "body"),
    ("push", "passive"): ("body",),
    ("place", "active"): ("base",),
    ("insert", "active"): ("base",),
    ("stack", "active"): ("base",),
    ("lift", "active"): ("base",),
    ("push", "active"): ("body",),
    ("place", "passive"): ("interior", "shelf", "top"),
    ("insert", "passive"): ("opening",),
    ("pour", "active"): ("spout", "opening"),
    ("pour", "passive"): ("opening",),
    ("water", "active"): ("spout",),
    ("water", "passive"): ("opening",),
    ("stack", "passive"): ("top",),
}
ASYMMETRIC_PARTS = ("handle", "spout")  # where the heading comes from when v_o lies on the axis


class RoleError(ValueError):
    """The (verb, role) pair names no object part (grasp's active side is the gripper)."""


def role_parts(action: str, role: str) -> tuple[str, ...]:
    try:
        return ROLE_PARTS[(action, role)]
    except KeyError:
        if role == "active" and action == "grasp":
            raise RoleError("the active region of grasp is the gripper's TCP, not a part of the object") from None
        raise RoleError(f"no object region serves ({action}, {role}); roles are active or passive and verbs "
                        "grasp, place, insert, pour, water, stack, lift, push") from None


def _floor(s: Surface) -> np.ndarray:
    """Upward-facing points open to the sky with walls all around: the floor of a cavity."""
    z = s.points[:, 2]
    return (~s.protrusion) & (s.normals[:, 2] > 0.5) & (s.enclosed >= 0.75) & ~s.covered & \
        (z < s.body_top - 2 * RIM_BAND * s.height)


def has_cavity(s: Surface) -> bool:
    """An open container: a cup, a bowl, a basket (not a shelf, which is covered; not a recess in the top of a solid,
    whose floor is high on it)."""
    floor = _floor(s)
    return bool(np.mean(floor) > 0.01 and np.median(s.points[floor, 2]) < CAVITY_FLOOR * s.height)


def part_masks(s: Surface) -> dict[str, np.ndarray]:
    """For every part name, which surface points show its geometric signature."""
    z, nz = s.points[:, 2], s.normals[:, 2]
    h = s.height
    onbody = ~s.protrusion
    cavity = has_cavity(s)
    floor_band = 0.04 * s.size  # flat objects (a cookie) need a band that vertex noise does not jump
    z_low = float(np.percentile(z, 0.5))
    handle = np.isin(s.component, [c for c, k in s.component_kind.items() if k == "handle"])
    spout = np.isin(s.component, [c for c, k in s.component_kind.items() if k == "spout"])
    base = (z <= z_low + max(BASE_BAND * h, floor_band)) & (nz < -0.3)
    top = onbody & (nz > 0.7) & (z >= s.body_top - max(TOP_BAND * h, floor_band)) & ~s.covered
    band = onbody & (z >= s.body_top - RIM_BAND * h)
    interior = onbody & ~band & (z > 0.02 * h) & ((s.facing_axis > 0.3) | _floor(s))
    shelf = (nz > 0.8) & s.covered & (s.enclosed >= 0.5) & ~base
    body = onbody & ~base & (s.facing_axis <= 0.3) & ~(band if cavity else top)
    return {
        "handle": handle,
        "spout": spout,
        "base": base,
        "top": top if not cavity else np.zeros_like(top),
        "opening": band if cavity else top,
        "interior": interior if cavity else np.zeros_like(interior),
        "shelf": shelf,
        "body": body,
    }
