"""Registered object poses on a real robot: fixed until grasped, carried with the hand, left where released."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from funcanon.robot.scene import RegisteredScene
from funcanon.transfer import matrix


def test_a_grasped_object_moves_with_the_hand_and_stays_where_it_is_released() -> None:
    kettle, cup = matrix(np.array([0.5, 0.0, 0.0]), np.array([0, 0, 0, 1.0])), matrix(np.array([0.4, 0.3, 0.0]),
                                                                                    np.array([0, 0, 0, 1.0]))
    scene = RegisteredScene({"kettle": kettle, "cup": cup})
    hand = matrix(np.array([0.45, 0.0, 0.12]), Rotation.from_euler("x", 180, degrees=True).as_quat())
    assert np.allclose(scene.pose("kettle", hand), kettle) and scene.held is None
    scene.grasp("kettle", hand)
    moved = matrix(np.array([0.4, 0.2, 0.3]), Rotation.from_euler("xy", [180, 40], degrees=True).as_quat())
    carried = scene.pose("kettle", moved)
    assert np.allclose(np.linalg.inv(carried) @ moved, np.linalg.inv(kettle) @ hand)  # the grasp is kept
    assert np.allclose(scene.pose("cup", moved), cup)  # what is not held stays
    scene.release(moved)
    assert scene.held is None and np.allclose(scene.pose("kettle", hand), carried)


def test_a_pose_that_is_no_transform_is_refused() -> None:
    with pytest.raises(ValueError, match="kettle"):
        RegisteredScene({"kettle": np.full((4, 4), np.nan)})
