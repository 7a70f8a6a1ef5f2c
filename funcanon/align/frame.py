"""The functional frame (DESIGN.md): origin v_o, z up, x the heading from the central axis to v_o; for a pour
through a spout, v_o is the spout's outlet.

Also where a place's v_o moves when a part overhangs it, the Geom-only ablation's frame (principal axes of the
footprint, no recognition) and the closed-form alignment yaw between two objects.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from funcanon.geometry import clearest, principal_heading, wrap

ON_AXIS = 0.12  # v_o closer to the axis than this fraction of the body radius lies "on the axis"
HAND_CLEARANCE = 0.03  # m: an overhang this near v_o (horizontally) is in the way of a hand lowering an object
OVERHUNG = 0.1  # the fraction of the floor near v_o that must be covered: an arch, not a noisy wall's stray ray
FLOOR_BAND = 0.01  # m: upward-facing points this near the lowest accepted point are the floor
WALL_RISE = 0.02  # m: accepted points this far above the floor are walls that bound a placed object
OUTLET_ROLES = ("pour/active", "water/active")  # where the frame of a spout is its outlet, where the liquid leaves
TIP_BAND = 0.08  # the far end of a spout, as a fraction of its length (at least TIP_MIN m): its opening
TIP_MIN = 0.003
ROOT_BAND = 0.2  # the near fifth of a spout, horizontally from the body's axis, is its root


@dataclass
class FrameResult:
    point: np.ndarray  # v_o (normalised frame)
    yaw: float
    symmetric: bool
    heading_from: str | None


def heading(point: np.ndarray, axis_xy: np.ndarray) -> float:
    d = np.asarray(point)[:2] - axis_xy
    return float(np.arctan2(d[1], d[0]))


def functional_frame(accepted: np.ndarray, axis_xy: np.ndarray, body_radius: float,
                     asymmetric: dict[str, np.ndarray]) -> FrameResult:
    """v_o = mean of the accepted points; its heading about the axis, or the next asymmetric part's."""
    return oriented(accepted.mean(axis=0), axis_xy, body_radius, asymmetric)


def outlet(points: np.ndarray, axis_xy: np.ndarray) -> np.ndarray:
    """The centre of a spout's opening at its tip: the mean of its points at the far end along its run (from its
    root, the points nearest the body's axis, through its middle), where poured liquid leaves."""
    c = points.mean(axis=0)
    r = np.linalg.norm(points[:, :2] - axis_xy, axis=1)
    root = points[r <= r.min() + ROOT_BAND * (r.max() - r.min())].mean(axis=0)
    d = c - root
    if np.linalg.norm(d) < 1e-9:
        return c
    t = (points - c) @ (d / np.linalg.norm(d))
    far = t >= t.max() - max(TIP_BAND * (t.max() - t.min()), TIP_MIN)
    return points[far].mean(axis=0)


def oriented(v: np.ndarray, axis_xy: np.ndarray, body_radius: float, asymmetric: dict[str, np.ndarray]
             ) -> FrameResult:
    """The frame at v_o: heading about the axis to v_o, or to the next asymmetric part, or symmetric."""
    if np.linalg.norm(v[:2] - axis_xy) >= ON_AXIS * body_radius:
        return FrameResult(v, heading(v, axis_xy), False, "functional_point")
    for name, pts in asymmetric.items():
        if len(pts) and np.linalg.norm(pts.mean(axis=0)[:2] - axis_xy) >= ON_AXIS * body_radius:
            return FrameResult(v, heading(pts.mean(axis=0), axis_xy), False, name)
    return FrameResult(v, 0.0, True, None)


def clear_of_overhang(frame: FrameResult, points: np.ndarray, normals: np.ndarray, covered: np.ndarray,
                      accepted: np.ndarray, axis_xy: np.ndarray, body_radius: float,
                      asymmetric: dict[str, np.ndarray]) -> FrameResult:
    """A place's v_o where an object lowered from above can reach it. When the floor near v_o is covered by another
    part (a basket's carrying handle arches over the middle of its floor), v_o moves, at the same height, over the
    accepted floor point farthest from the walls and from the overhang's shadow; otherwise (a bowl, a pot: nothing
    overhangs; a shelf: everything does) the frame is returned unchanged. `covered` is a ray cue, so a tenth of the
    floor near v_o must be covered (a noisy wall hides a few floor points from the sky)."""
    z = points[:, 2]
    floor_z = float(z[accepted].min())
    floor = (normals[:, 2] > 0.8) & (z < floor_z + FLOOR_BAND)
    shadow = floor & covered
    free = floor & accepted & ~covered
    near = np.linalg.norm(points[:, :2] - frame.point[:2], axis=1) < HAND_CLEARANCE
    if not free.any() or (shadow & near).sum() < OVERHUNG * max((floor & near).sum(), 1):
        return frame
    obstacles = np.vstack([points[accepted & (z >= floor_z + WALL_RISE), :2], points[shadow, :2]])
    spot = points[free][clearest(points[free, :2], obstacles)[0]]
    return oriented(np.array([spot[0], spot[1], frame.point[2]]), axis_xy, body_radius, asymmetric)


def frame_for(verb_role: str, points: np.ndarray, normals: np.ndarray, covered: np.ndarray, accepted: np.ndarray,
              axis_xy: np.ndarray, body_radius: float, asymmetric: dict[str, np.ndarray], part: str | None = None
              ) -> FrameResult:
    """The functional frame of the `accepted` surface points (a mask over `points`) for "verb/role": DESIGN.md's
    mean and heading; a spout's outlet where the verb pours through it; for a place `clear_of_overhang`."""
    if part == "spout" and verb_role in OUTLET_ROLES:
        return oriented(outlet(points[accepted], axis_xy), axis_xy, body_radius, asymmetric)
    frame = functional_frame(points[accepted], axis_xy, body_radius, asymmetric)
    if verb_role == "place/passive":
        frame = clear_of_overhang(frame, points, normals, covered, accepted, axis_xy, body_radius, asymmetric)
    return frame


def geometric_frame(points: np.ndarray, axis_xy: np.ndarray) -> FrameResult:
    """Geom-only: the centroid, and the footprint's major principal axis signed by the third moment."""
    yaw, ratio = principal_heading(points[:, :2])
    if ratio > 0.9:
        return FrameResult(points.mean(axis=0), 0.0, True, None)
    return FrameResult(points.mean(axis=0), yaw, False, "principal_axis")


def alignment_yaw(yaw_source: float, yaw_target: float) -> float:
    """The rotation about z minimising |R v_s - v_t|: the difference of the two headings."""
    return wrap(yaw_target - yaw_source)
