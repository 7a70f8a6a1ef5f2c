"""Depth cameras on a real robot: intrinsics, a sensor's raw depth in metres with its holes left out, the camera's
pose from a calibration file (and the reasons a file is refused), and the RealSense without a device or its
package."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from funcanon.perception.depth import backproject
from funcanon.robot.camera import RealSenseCamera, intrinsics_matrix, load_camera_pose, metric_depth


def test_raw_depth_becomes_metres_and_its_holes_no_points() -> None:
    raw = np.array([[0, 1000], [250, 0]], dtype=np.uint16)
    depth = metric_depth(raw, 0.001)
    assert depth[0, 1] == pytest.approx(1.0) and depth[1, 0] == pytest.approx(0.25)
    assert np.isinf(depth[0, 0]) and np.isinf(depth[1, 1])
    points = backproject(intrinsics_matrix(100.0, 100.0, 0.5, 0.5), depth, np.eye(4))
    assert len(points) == 2 and not (np.linalg.norm(points, axis=1) < 1e-9).any()  # none at the camera's centre


def test_the_camera_pose_is_read_in_either_form(tmp_path: Path) -> None:
    quat = Rotation.from_euler("xyz", [170, 5, 80], degrees=True).as_quat()
    (tmp_path / "a.json").write_text(json.dumps({"position": [0.6, -0.4, 0.7], "quat_xyzw": (2 * quat).tolist()}))
    pose = load_camera_pose(tmp_path / "a.json")
    got = Rotation.from_matrix(pose[:3, :3]).as_quat()
    assert np.allclose(pose[:3, 3], [0.6, -0.4, 0.7]) and (np.allclose(got, quat) or np.allclose(got, -quat))
    (tmp_path / "b.json").write_text(json.dumps({"matrix": pose.tolist()}))
    assert np.allclose(load_camera_pose(tmp_path / "b.json"), pose)


@pytest.mark.parametrize(("text", "needle"), [
    (None, "cannot read"),
    ("{not json", "not JSON"),
    ("[1, 2]", "needs position"),
    ('{"position": [0, 0], "quat_xyzw": [0, 0, 0, 1]}', "position (3 values)"),
    ('{"position": [0, 0, 0], "quat_xyzw": [0, 0, 0, 0]}', "quat_xyzw (4)"),
    ('{"matrix": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}', "not a rigid"),
    ('{"matrix": [[1, 0, 0], [0, 1, 0]]}', "not a rigid"),
])
def test_a_bad_camera_pose_file_says_what_is_wrong(tmp_path: Path, text: str | None, needle: str) -> None:
    path = tmp_path / "pose.json"
    if text is not None:
        path.write_text(text)
    with pytest.raises(ValueError, match=re.escape(needle)):
        load_camera_pose(path)


def test_the_realsense_without_a_camera_attached_says_so() -> None:
    """The real pyrealsense2 (a dev dependency): streams configured and the pipeline started, which finds no
    device on a machine without one."""
    with pytest.raises(RuntimeError, match="no RealSense camera could be started: No device connected"):
        RealSenseCamera(np.eye(4))
    with pytest.raises(RuntimeError, match=r"\(serial 123\)"):
        RealSenseCamera(np.eye(4), serial="123")


def test_the_realsense_says_which_package_it_needs(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # as where it is not installed: the import fails
    with pytest.raises(RuntimeError, match="pip install pyrealsense2"):
        RealSenseCamera(np.eye(4))
