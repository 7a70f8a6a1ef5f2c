"""The functional frame (DESIGN.md): origin v_o, z up, x the heading from the central axis to v_o.

Also the Geom-only ablation's frame (principal axes of the footprint, no recognition) and the closed-form
alignment yaw between two objects.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from funcanon.geometry import principal_heading, wrap

ON_AXIS = 0.12  # v_o closer to the axis than this fraction of the body radius lies "on the axis"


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
    v = accepted.mean(axis=0)
    if np.linalg.norm(v[:2] - axis_xy) >= ON_AXIS * body_radius:
        return FrameResult(v, heading(v, axis_xy), False, "functional_point")
    for name, pts in asymmetric.items():
        if len(pts) and np.linalg.norm(pts.mean(axis=0)[:2] - axis_xy) >= ON_AXIS * body_radius:
            return FrameResult(v, heading(pts.mean(axis=0), axis_xy), False, name)
    return FrameResult(v, 0.0, True, None)


def geometric_frame(points: np.ndarray, axis_xy: np.ndarray) -> FrameResult:
    """Geom-only: the centroid, and the footprint's major principal axis signed by the third moment."""
    yaw, ratio = principal_heading(points[:, :2])
    if ratio > 0.9:
        return FrameResult(points.mean(axis=0), 0.0, True, None)
    return FrameResult(points.mean(axis=0), yaw, False, "principal_axis")


def alignment_yaw(yaw_source: float, yaw_target: float) -> float:
    """The rotation about z minimising |R v_s - v_t|: the difference of the two headings."""
    return wrap(yaw_target - yaw_source)
