"""A sim camera (PyBullet's TinyRenderer, no GPU needed) and episode recording to an animated GIF."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pybullet as pb

from funcanon.sim.world import World


@dataclass
class Camera:
    """A pinhole camera looking at `target` from `eye` (world frame, metres)."""

    eye: tuple[float, float, float] = (0.55, -0.75, 0.55)
    target: tuple[float, float, float] = (0.0, 0.0, 0.08)
    width: int = 320
    height: int = 240
    fov_deg: float = 50.0

    def render(self, world: World) -> np.ndarray:
        """(H, W, 3) uint8 RGB."""
        view = pb.computeViewMatrix(self.eye, self.target, [0, 0, 1])
        proj = pb.computeProjectionMatrixFOV(self.fov_deg, self.width / self.height, 0.05, 5.0)
        _, _, rgba, _, _ = pb.getCameraImage(self.width, self.height, view, proj, renderer=pb.ER_TINY_RENDERER,
                                             physicsClientId=world.client)
        return np.asarray(rgba, dtype=np.uint8).reshape(self.height, self.width, 4)[..., :3]


@dataclass
class Recorder:
    """Collects frames from a camera at `hz` of simulated time while attached to a world."""

    camera: Camera = field(default_factory=Camera)
    hz: float = 10.0
    frames: list[np.ndarray] = field(default_factory=list)

    def attach(self, world: World) -> Recorder:
        world.observe(lambda w: self.frames.append(self.camera.render(w)), every=round(1 / (self.hz * world.time_step)))
        return self

    def save(self, path: str | Path) -> Path:
        """Write the frames as an animated GIF."""
        from PIL import Image

        path = Path(path)
        if not self.frames:
            raise ValueError("no frames were recorded")
        if path.suffix.lower() != ".gif":
            raise ValueError(f"episodes are recorded as animated GIF: use a .gif path, not '{path.suffix}'")
        path.parent.mkdir(parents=True, exist_ok=True)
        images = [Image.fromarray(f) for f in self.frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / self.hz), loop=0)
        return path
