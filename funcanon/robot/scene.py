"""Object poses on a real robot, in its base frame. `RegisteredScene`: each object's pose is registered once
(measured by the user: a fiducial, a calibrated camera), and an object the gripper holds moves with the hand through
the grasp transform taken when the grasp closed; good for objects that stay where they were put until the robot picks
them up: one pushed or dropped is lost, and nothing there can tell. `TrackedScene`: the registered poses are where a
depth camera's tracking starts, and every observation follows each object in the camera's latest frame."""

from __future__ import annotations

from collections import Counter

import numpy as np
import trimesh

from funcanon.perception.depth import DepthTracker
from funcanon.robot.camera import DepthCamera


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

    def observe(self, ee: np.ndarray) -> dict[str, np.ndarray]:
        """Every object's pose, the hand being at `ee` (4 x 4)."""
        return {name: self.pose(name, ee) for name in self.names}

    def close(self) -> None:
        """Release what the scene holds: nothing here (a tracked scene, its camera)."""


class TrackedScene(RegisteredScene):
    """Registered poses as tracking's first poses, then each object followed in a depth camera's frames by
    `DepthTracker` (ICP from its last pose; the held object from where the hand's motion since took it): an object
    moved by hand, pushed, or slipping in the gripper is followed, by up to about its own size between two
    observations. A frame in which an object's fit matches little keeps its pose before and counts in `lost`.
    The fingers round a held object are not masked out (a real robot's own pixels need its model rendered at its
    joint states), so they may pull that object's fit toward them."""

    def __init__(self, poses: dict[str, np.ndarray], meshes: dict[str, trimesh.Trimesh], camera: DepthCamera,
                 floor_z: float | None = 0.0) -> None:
        super().__init__(poses)
        missing = sorted(set(self._poses) - set(meshes))
        if missing:
            raise ValueError(f"no mesh to track {', '.join(missing)} by")
        self.camera = camera
        # floor_z: the table top in the base frame, whose points tracking leaves out
        self.trackers = {n: DepthTracker(meshes[n], camera.cam_to_base, floor_z=floor_z) for n in self._poses}
        for name, tracker in self.trackers.items():
            tracker.start(camera.K, self._poses[name])
        self.lost: Counter[str] = Counter()

    def pose(self, name: str, ee: np.ndarray) -> np.ndarray:
        """Where `name` was last seen (a held one too: the camera sees where it is, the grasp transform only says
        where it was when the grasp closed)."""
        return self._poses[name].copy()

    def observe(self, ee: np.ndarray) -> dict[str, np.ndarray]:
        """Every object followed into the camera's latest frame, the hand being at `ee` (4 x 4)."""
        rgb, depth = self.camera.frame()
        for name, tracker in self.trackers.items():
            self._poses[name] = tracker.follow(rgb, depth, ee, held=name == self.held)
            self.lost[name] += int(tracker.lost)
        return super().observe(ee)

    def close(self) -> None:
        self.camera.close()
