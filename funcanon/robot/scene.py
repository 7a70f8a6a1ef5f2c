"""Object poses on a real robot without a pose tracker: each object's pose is registered once, in the robot's base
frame (measured by the user: a fiducial, a calibrated camera), and an object the gripper holds moves with the hand
through the grasp transform taken when the grasp closed. Good for objects that stay where they were put until the
robot picks them up; an object pushed or dropped is lost, and nothing here can tell."""

from __future__ import annotations

import numpy as np


class RegisteredScene:
    """Poses (4 x 4, base frame) by object name; `grasp` and `release` follow what the hand carries."""

    def __init__(self, poses: dict[str, np.ndarray]) -> None:
        self._poses = {name: np.asarray(p, float) for name, p in poses.items()}
        for name, p in self._poses.items():
            if p.shape != (4, 4) or not np.isfinite(p).all():
                raise ValueError(f"the pose of '{name}' is not a finite 4 x 4 transform")
        self.held: str | None = None
        self._grasp = np.eye(4)  # the hand's pose in the held object's frame

    @property
    def names(self) -> list[str]:
        return list(self._poses)

    def grasp(self, name: str, ee: np.ndarray) -> None:
        """The gripper closed on `name` with the hand at `ee` (4 x 4): from now on it moves with the hand."""
        self.held, self._grasp = name, np.linalg.inv(self._poses[name]) @ ee

    def release(self, ee: np.ndarray) -> None:
        """The gripper opened with the hand at `ee`: the object stays where the hand left it."""
        if self.held is not None:
            self._poses[self.held] = self.pose(self.held, ee)
        self.held = None

    def pose(self, name: str, ee: np.ndarray) -> np.ndarray:
        """Where `name` is, the hand being at `ee` (4 x 4)."""
        if name == self.held:
            return np.asarray(ee @ np.linalg.inv(self._grasp))
        return self._poses[name].copy()
