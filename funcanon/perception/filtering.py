"""Smoothing of tracked object poses before the policy reads them.

A tracker's reading of an object carries noise that each chunk's targets inherit (they are mapped from the
object's frame as last read). An object on the table stays where it is for most of a step, and a held one stays
where it is in the hand, whose own pose the arm knows exactly; so the mean of the last few readings, taken in the
world's frame or in the hand's, is as good a pose with the noise shrunk by the square root of their number."""

from __future__ import annotations

from collections import deque

import numpy as np
from scipy.spatial.transform import Rotation

DEFAULT_WINDOW = 10  # readings: 1 s at the policy's 10 Hz, noise shrunk about 3x


def mean_pose(poses: np.ndarray) -> np.ndarray:
    """The mean of (N, 4, 4) rigid poses: the mean position and the chordal L2 mean rotation (scipy's)."""
    out = np.eye(4)
    out[:3, :3] = Rotation.from_matrix(poses[:, :3, :3]).mean().as_matrix()
    out[:3, 3] = poses[:, :3, 3].mean(axis=0)
    return out


class PoseFilter:
    """One object's pose, the mean of its last `window` readings: in the hand's frame while the object is held, in
    the world's while it is not. A reading taken the other way from the last starts the window again (a grasp or a
    release moves the object from one frame to the other); `window` 1 passes readings through."""

    def __init__(self, window: int = DEFAULT_WINDOW) -> None:
        if window < 1:
            raise ValueError(f"the filter's window must be at least 1 reading, not {window}")
        self.readings: deque[np.ndarray] = deque(maxlen=window)
        self.in_hand: bool | None = None

    def __call__(self, pose: np.ndarray, hand: np.ndarray | None = None) -> np.ndarray:
        """The filtered world pose for a reading `pose` (4x4, world); `hand` is the TCP's pose when the object is
        held, None when it is not."""
        held = hand is not None
        if held != self.in_hand:
            self.readings.clear()
            self.in_hand = held
        if self.readings.maxlen == 1:
            return np.asarray(pose)
        self.readings.append(np.linalg.inv(hand) @ pose if hand is not None else np.asarray(pose))
        smoothed = mean_pose(np.stack(self.readings))
        return hand @ smoothed if hand is not None else smoothed
