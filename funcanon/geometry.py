"""Poses and rotations (scipy.spatial.transform) and the planar geometry the frames are built from."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation


def wrap(angle: float) -> float:
    """An angle in (-pi, pi]."""
    a = float(np.arctan2(np.sin(angle), np.cos(angle)))
    return a if a > -np.pi else np.pi


def yaw_rotation(yaw: float) -> np.ndarray:
    """3x3 rotation about z."""
    return Rotation.from_euler("z", yaw).as_matrix()


def pose_matrix(position: np.ndarray, yaw: float) -> np.ndarray:
    """4x4 pose: rotation about z by `yaw`, then translation to `position`."""
    m = np.eye(4)
    m[:3, :3] = yaw_rotation(yaw)
    m[:3, 3] = position
    return m


def principal_heading(xy: np.ndarray, weights: np.ndarray | None = None) -> tuple[float, float]:
    """Heading of the major principal axis of planar points, signed by the third moment along it, and the
    ratio of minor to major variance (near 1: no preferred direction)."""
    w = np.full(len(xy), 1.0 / len(xy)) if weights is None else weights / max(float(weights.sum()), 1e-12)
    d = xy - (xy * w[:, None]).sum(axis=0)
    evals, evecs = np.linalg.eigh((d * w[:, None]).T @ d)
    major = evecs[:, -1]
    if float((w * (d @ major) ** 3).sum()) < 0:
        major = -major
    return float(np.arctan2(major[1], major[0])), float(evals[0] / max(evals[-1], 1e-18))


def clearest(candidates_xy: np.ndarray, obstacles_xy: np.ndarray) -> tuple[int, float]:
    """The candidate farthest (in plan) from every obstacle point, and that distance: where to put something down
    clear of walls and overhangs."""
    d = cKDTree(obstacles_xy).query(candidates_xy)[0]
    k = int(np.argmax(d))
    return k, float(d[k])
