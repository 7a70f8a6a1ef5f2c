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

    near: float = 0.05
    far: float = 5.0

    def _capture(self, world: World) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        view = pb.computeViewMatrix(self.eye, self.target, [0, 0, 1])
        proj = pb.computeProjectionMatrixFOV(self.fov_deg, self.width / self.height, self.near, self.far)
        _, _, rgba, depth, seg = pb.getCameraImage(self.width, self.height, view, proj,
                                                   renderer=pb.ER_TINY_RENDERER, physicsClientId=world.client)
        shape = (self.height, self.width)
        return (np.asarray(rgba, dtype=np.uint8).reshape(*shape, 4)[..., :3], np.asarray(depth).reshape(shape),
                np.asarray(seg).reshape(shape))

    def render(self, world: World) -> np.ndarray:
        """(H, W, 3) uint8 RGB."""
        return self._capture(world)[0]

    @property
    def K(self) -> np.ndarray:
        """Pinhole intrinsics (OpenCV convention, pixels)."""
        f = self.height / 2 / np.tan(np.radians(self.fov_deg) / 2)
        return np.array([[f, 0.0, (self.width - 1) / 2], [0.0, f, (self.height - 1) / 2], [0.0, 0.0, 1.0]])

    @property
    def pose(self) -> np.ndarray:
        """Camera-to-world 4x4 (OpenCV convention: x right, y down, z forward)."""
        z = np.subtract(self.target, self.eye)
        z /= np.linalg.norm(z)
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        m = np.eye(4)
        m[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
        m[:3, 3] = self.eye
        return m

    def rgbd(self, world: World) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """RGB, depth in metres along the optical axis, and the segmentation (body id per pixel, -1 none)."""
        rgb, buf, seg = self._capture(world)
        depth = self.far * self.near / (self.far - (self.far - self.near) * buf)
        return rgb, depth, seg


class WorldCamera:
    """A sim camera as a `funcanon.robot.camera.DepthCamera` over `world` (its world frame as the robot's base):
    the real robot's tracking path, run in the sim."""

    def __init__(self, world: World, camera: Camera | None = None) -> None:
        self.world, self.camera = world, camera or Camera()
        self.K, self.cam_to_base = self.camera.K, self.camera.pose

    def frame(self) -> tuple[np.ndarray | None, np.ndarray]:
        rgb, depth, _ = self.camera.rgbd(self.world)
        return rgb, depth

    def close(self) -> None:
        """Nothing to release: the world is its owner's."""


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
