"""A tracker that knows the truth: the true pose (from a simulator) with the failure modes of the paper's analysis
added: Gaussian position and rotation noise, and dropped frames (the last pose is returned again, and `dropped`
says so), behind the tracker interface of funcanon.perception.depth."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial.transform import Rotation


class GroundTruthTracker:
    """The true pose of one object (`read`: a sim's, say), with configurable noise and frame drops (deterministic
    for a seed)."""

    def __init__(self, read: Callable[[], np.ndarray], position_sigma: float = 0.0, rotation_sigma_deg: float = 0.0,
                 drop_rate: float = 0.0, seed: int = 0) -> None:
        if not 0.0 <= drop_rate < 1.0:
            raise ValueError("drop_rate must be in [0, 1)")
        self.read = read
        self.position_sigma, self.rotation_sigma = position_sigma, np.radians(rotation_sigma_deg)
        self.drop_rate = drop_rate
        self.rng = np.random.default_rng(seed)
        self.last: np.ndarray | None = None
        self.dropped = False

    def _observe(self) -> np.ndarray:
        m = np.array(self.read(), dtype=float)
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
