"""Depth cameras for tracking objects on a real robot: what a `DepthCamera` gives (intrinsics, its pose in the
robot's base frame, aligned colour and metric depth frames), an Intel RealSense through `pyrealsense2`, and the
camera's pose read from a calibration file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from funcanon.geometry import matrix


class DepthCamera(Protocol):
    """A calibrated depth camera. `K`: pinhole intrinsics (OpenCV convention, pixels); `cam_to_base`: the camera's
    pose in the robot's base frame (4 x 4, OpenCV axes: x right, y down, z forward)."""

    K: np.ndarray
    cam_to_base: np.ndarray

    def frame(self) -> tuple[np.ndarray | None, np.ndarray]:
        """The latest colour image (H, W, 3) or None, and depth (H, W) in metres along the optical axis, `inf`
        where the camera measured nothing."""
        ...

    def close(self) -> None: ...


def intrinsics_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """The 3 x 3 pinhole matrix of focal lengths and principal point (pixels)."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def metric_depth(raw: np.ndarray, scale: float) -> np.ndarray:
    """A depth sensor's integer image in metres (`scale`: metres per unit); 0, no measurement, becomes `inf`, which
    back-projection leaves out (as 0 it would put points at the camera's centre)."""
    depth = np.asarray(raw, dtype=float) * scale
    depth[np.asarray(raw) == 0] = np.inf
    return depth


def load_camera_pose(path: str | Path) -> np.ndarray:
    """The camera's pose in the base frame from a JSON file of a hand-eye calibration: `{"position": [x, y, z],
    "quat_xyzw": [x, y, z, w]}` (metres; the request's pose format) or `{"matrix": 4 x 4}`. ValueError naming
    what is wrong."""
    try:
        data = json.loads(Path(path).read_text())
    except OSError as e:
        raise ValueError(f"cannot read the camera's pose from {path}: {e.strerror}") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"the camera's pose file {path} is not JSON: {e.msg}") from None
    if not isinstance(data, dict):
        raise ValueError(f"the camera's pose file {path} needs position and quat_xyzw, or matrix")
    try:
        if "matrix" in data:
            pose = np.asarray(data["matrix"], dtype=float)
        else:
            position, quat = np.asarray(data["position"], dtype=float), np.asarray(data["quat_xyzw"], dtype=float)
            if position.shape != (3,) or quat.shape != (4,) or not np.linalg.norm(quat) > 0:
                raise ValueError
            pose = matrix(position, quat / np.linalg.norm(quat))
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"the camera's pose file {path} needs position (3 values) and quat_xyzw (4), "
                         "or matrix (4 x 4)") from None
    rotation = pose[:3, :3] if pose.shape == (4, 4) else None
    if rotation is None or not np.isfinite(pose).all() or not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-4) \
            or not np.allclose(pose[3], [0, 0, 0, 1]):
        raise ValueError(f"the camera's pose in {path} is not a rigid 4 x 4 transform")
    return pose


class RealSenseCamera:
    """An Intel RealSense (D400 series) through `pyrealsense2`: depth aligned to the colour image, in metres.
    Not run against a camera in this project's tests (none is attached); `pyrealsense2` is an optional
    dependency (`pip install pyrealsense2`)."""

    def __init__(self, cam_to_base: np.ndarray, serial: str = "", width: int = 640, height: int = 480,
                 fps: int = 30) -> None:
        try:
            import pyrealsense2 as rs
        except ImportError:
            raise RuntimeError("the RealSense camera needs pyrealsense2: pip install pyrealsense2") from None
        self.cam_to_base = np.asarray(cam_to_base, dtype=float)
        config = rs.config()
        if serial:
            config.enable_device(serial)
        config.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
        config.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
        self.pipeline: Any = rs.pipeline()
        try:
            config.resolve(rs.pipeline_wrapper(self.pipeline))  # at once where no such camera is attached
            profile = self.pipeline.start(config)
        except RuntimeError as e:
            raise RuntimeError(f"no RealSense camera could be started{' (serial ' + serial + ')' if serial else ''}: "
                               f"{e}") from None
        self.scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
        self.align = rs.align(rs.stream.color)
        i = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self.K = intrinsics_matrix(i.fx, i.fy, i.ppx, i.ppy)

    def frame(self) -> tuple[np.ndarray | None, np.ndarray]:
        frames = self.align.process(self.pipeline.wait_for_frames())
        depth, colour = frames.get_depth_frame(), frames.get_color_frame()
        rgb = np.asanyarray(colour.get_data()).copy() if colour else None
        return rgb, metric_depth(np.asanyarray(depth.get_data()), self.scale)

    def close(self) -> None:
        self.pipeline.stop()
