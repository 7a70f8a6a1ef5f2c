"""Facing the actor. A symmetric object's functional frame has a free yaw (a cup looks the same from every side),
so the data hold its steps at every heading the object happened to stand at, and the policy would have to learn
each pour once per heading. With `PolicyConfig.face_actor` the policy observes and predicts such a step in the
object's frame turned about its z-axis to face the actor's latest observed position (the actor on the frame's +x
axis): every pour into a cup from the left then looks alike. Asymmetric frames are left as they are."""

from __future__ import annotations

import numpy as np


def facing(poses: np.ndarray) -> np.ndarray:
    """(3, 3): the turn about z that brings the frame's +x axis under the last pose's position (identity for a
    position on the axis)."""
    x, y = poses[-1, 0], poses[-1, 1]
    theta = np.arctan2(y, x) if np.hypot(x, y) > 1e-9 else 0.0
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def turn_poses(poses: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """(T, k >= 9) poses (position + rot6d first, other channels kept) in the frame turned by `rot`;
    `turn_poses(turned, rot.T)` turns them back."""
    out = np.array(poses, copy=True)
    for a in (0, 3, 6):
        out[:, a:a + 3] = poses[:, a:a + 3] @ rot
    return out


def turn_cloud(cloud: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """(n, 4) cloud (xyz + mask) in the frame turned by `rot`."""
    out = np.array(cloud, copy=True)
    out[:, :3] = cloud[:, :3] @ rot
    return out


def face(poses: np.ndarray, object_cloud: np.ndarray, start: np.ndarray | None = None
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An observation of a step on a symmetric object turned to face its actor (where it stood at the step's
    `start`, else its latest pose): the poses, the object's cloud and the turn (give it to `turn_poses(chunk,
    rot.T)` to bring the predicted chunk back)."""
    rot = facing(poses if start is None else start)
    return turn_poses(poses, rot), turn_cloud(object_cloud, rot), rot
