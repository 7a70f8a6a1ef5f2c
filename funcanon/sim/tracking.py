"""The sim's own pose tracker: `GroundTruthTracker` reads the sim's true pose and adds the failure modes of the
paper's analysis (Gaussian position and rotation noise, and dropped frames: the last pose is returned again, and
`dropped` says so), behind the interface of funcanon.tracking."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from funcanon.sim.world import World


class GroundTruthTracker:
    """The true pose of one object, with configurable noise and frame drops (deterministic for a seed)."""

    def __init__(self, world: World, name: str, position_sigma: float = 0.0, rotation_sigma_deg: float = 0.0,
                 drop_rate: float = 0.0, seed: int = 0) -> None:
        if name not in world.bodies:
            raise KeyError(f"no object named '{name}' in the world")
        if not 0.0 <= drop_rate < 1.0:
            raise ValueError("drop_rate must be in [0, 1)")
        self.world, self.name = world, name
        self.position_sigma, self.rotation_sigma = position_sigma, np.radians(rotation_sigma_deg)
        self.drop_rate = drop_rate
        self.rng = np.random.default_rng(seed)
        self.last: np.ndarray | None = None
        self.dropped = False

    def _observe(self) -> np.ndarray:
        m = true_pose(self.world, self.name)
        noise_rot = Rotation.from_rotvec(self.rng.normal(0.0, self.rotation_sigma, 3) if self.rotation_sigma else
                                         np.zeros(3))
        m[:3, :3] = noise_rot.as_matrix() @ m[:3, :3]
        m[:3, 3] += self.rng.normal(0.0, self.position_sigma, 3) if self.position_sigma else 0.0
        return m

    def register(self, K: np.ndarray | None = None, rgb: np.ndarray | None = None, depth: np.ndarray | None = None,
                 mask: np.ndarray | None = None) -> np.ndarray:
        """The first pose (never dropped); the images are not needed by this tracker."""
        self.dropped = False
        self.last = self._observe()
        return self.last.copy()

    def track(self, rgb: np.ndarray | None = None, depth: np.ndarray | None = None) -> np.ndarray:
        """The next pose; with probability `drop_rate` the frame is lost and the last pose comes back."""
        if self.last is None:
            raise RuntimeError("call register() before track()")
        self.dropped = bool(self.rng.uniform() < self.drop_rate)
        if not self.dropped:
            self.last = self._observe()
        return self.last.copy()


def true_pose(world: World, name: str) -> np.ndarray:
    """An object's ground-truth 4x4 pose."""
    pos, quat = world.pose(name)
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(quat).as_matrix()
    m[:3, 3] = pos
    return m
