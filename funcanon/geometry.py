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


def matrix(position: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    """4x4 from a position and a quaternion (x, y, z, w)."""
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(quat_xyzw).as_matrix()
    m[:3, 3] = position
    return m


def matrices(poses: np.ndarray) -> np.ndarray:
    """(T, 4, 4) from (T, 7) position + quat_xyzw rows."""
    poses = np.atleast_2d(poses)
    m = np.tile(np.eye(4), (len(poses), 1, 1))
    m[:, :3, :3] = Rotation.from_quat(poses[:, 3:7]).as_matrix()
    m[:, :3, 3] = poses[:, :3]
    return m


def to_pose7(m: np.ndarray) -> np.ndarray:
    """(T, 7) position + quat_xyzw from (T, 4, 4)."""
    m = np.asarray(m).reshape(-1, 4, 4)
    return np.hstack([m[:, :3, 3], Rotation.from_matrix(m[:, :3, :3]).as_quat()])


def rot6d(m: np.ndarray) -> np.ndarray:
    """(T, 9) position + 6-D rotation (the first two columns of the rotation matrix) from (T, 4, 4)."""
    m = np.asarray(m).reshape(-1, 4, 4)
    return np.hstack([m[:, :3, 3], m[:, :3, 0], m[:, :3, 1]])


def heading(m: np.ndarray) -> float:
    """The heading of a frame's x axis in the world's plane (rad)."""
    x = m[:3, 0]
    return float(np.arctan2(x[1], x[0]))


def with_yaw(m: np.ndarray, yaw: float) -> np.ndarray:
    """A z-up frame turned about its own z to heading `yaw` in the world."""
    out = m.copy()
    out[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
    return out


def free_yaw(symmetric_yaw: str, symmetric: bool) -> bool:
    """Whether a policy that learnt `symmetric_yaw` (PolicyConfig: "world" or "body") reads a frame at world
    heading 0 (`observed_frame`): a symmetric one, for a policy of data format 6 or later."""
    return symmetric and symmetric_yaw == "world"


def observed_frame(object_world: np.ndarray, symmetric: bool) -> np.ndarray:
    """An object's frame in the world (4x4) as the policy reads poses in it: one whose yaw is free (a cup's
    opening) at heading 0, for its yaw is no property of the object and the same pour should read the same however
    the cup stands; any other as it is."""
    return with_yaw(object_world, 0.0) if symmetric else object_world


def from_rot6d(v: np.ndarray) -> np.ndarray:
    """(T, 4, 4) from (T, 9) position + rot6d, the columns made orthonormal (Gram-Schmidt)."""
    v = np.atleast_2d(v)
    a, b = v[:, 3:6], v[:, 6:9]
    x = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b - (x * b).sum(1, keepdims=True) * x
    y = b / np.linalg.norm(b, axis=1, keepdims=True)
    m = np.tile(np.eye(4), (len(v), 1, 1))
    m[:, :3, 0], m[:, :3, 1], m[:, :3, 2], m[:, :3, 3] = x, y, np.cross(x, y), v[:, :3]
    return m


def relative_pose(object_world: np.ndarray, actor_world: np.ndarray) -> np.ndarray:
    """(9,): the actor's functional frame in the object's, position + rot6d: what the policy observes."""
    return np.asarray(rot6d((np.linalg.inv(object_world) @ actor_world)[None])[0])
