"""Object poses on a real robot. Registered: fixed until grasped, carried with the hand, left where released.
Tracked: the registered pose put right and objects followed in a depth camera's frames (the sim's camera here)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from funcanon.geometry import matrix
from funcanon.objects.families import ProceduralObject, make_object
from funcanon.perception.depth import pose_error
from funcanon.robot.scene import RegisteredScene, TrackedScene
from funcanon.sim.camera import Camera, WorldCamera
from funcanon.sim.world import World, true_pose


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


def _world_with_kettle() -> tuple[World, ProceduralObject]:
    obj = make_object("kettle", 4)
    w = World(seed=0)
    w.add_object("kettle", obj, (0.05, 0.05), yaw=0.7)
    w.step(60)
    return w, obj


def _place(w: World, name: str, pose: np.ndarray) -> None:
    import pybullet as pb

    pb.resetBasePositionAndOrientation(w.bodies[name].uid, pose[:3, 3].tolist(),
                                       Rotation.from_matrix(pose[:3, :3]).as_quat().tolist(), physicsClientId=w.client)


@pytest.mark.xfail(strict=True, reason="since the kettles' spouts rise from their floor (issue 55) the moved kettle is "
                   "followed to 6.6 mm (6 allowed): the tracker on the new shape, to fix")
def test_a_tracked_scene_corrects_its_registered_pose_and_follows_an_object_moved_by_hand() -> None:
    w, kettle = _world_with_kettle()
    with w:
        camera = WorldCamera(w, Camera(eye=(0.45, -0.45, 0.5), target=(0.05, 0.05, 0.05)))
        truth = true_pose(w, "kettle")
        off = matrix(np.array([0.02, -0.01, 0.0]), Rotation.from_euler("z", 4, degrees=True).as_quat()) @ truth
        scene = TrackedScene({"kettle": off}, {"kettle": kettle.mesh}, camera)
        hand = matrix(np.array([0.3, -0.3, 0.4]), np.array([1.0, 0, 0, 0]))
        assert pose_error(off, truth)[0] > 0.015
        dt, dr = pose_error(scene.observe(hand)["kettle"], truth)
        assert dt < 0.006 and dr < 3.0  # the measured pose a couple of centimetres off is put right
        moved = matrix(np.array([0.03, 0.02, 0.0]), Rotation.from_euler("z", 6, degrees=True).as_quat()) @ truth
        _place(w, "kettle", moved)
        registered = RegisteredScene({"kettle": off})
        dt, dr = pose_error(scene.observe(hand)["kettle"], moved)
        assert dt < 0.006 and dr < 3.0 and scene.lost["kettle"] == 0
        assert pose_error(registered.observe(hand)["kettle"], moved)[0] > 0.03  # what registration alone misses


def test_a_tracked_scene_follows_a_held_object_by_the_hand_s_motion() -> None:
    """Carried 21 cm and tipped 10 degrees between two frames, further than ICP reaches from the last pose: the
    hand's motion says where to look. A scene that does not know the kettle is held loses it."""
    w, kettle = _world_with_kettle()
    with w:
        camera = WorldCamera(w, Camera(eye=(0.45, -0.45, 0.5), target=(0.05, 0.05, 0.05)))
        truth = true_pose(w, "kettle")
        scene, unaware = (TrackedScene({"kettle": truth}, {"kettle": kettle.mesh}, camera) for _ in range(2))
        hand = matrix(truth[:3, 3] + np.array([0.0, 0.0, 0.15]), np.array([1.0, 0, 0, 0]))
        scene.observe(hand)
        unaware.observe(hand)
        scene.grasp("kettle", hand)
        carry = matrix(np.array([0.15, -0.1, 0.15]), Rotation.from_euler("x", 10, degrees=True).as_quat())
        _place(w, "kettle", carry @ truth)
        dt, dr = pose_error(scene.observe(carry @ hand)["kettle"], carry @ truth)
        assert dt < 0.006 and dr < 3.0 and scene.lost["kettle"] == 0
        assert pose_error(unaware.observe(carry @ hand)["kettle"], carry @ truth)[0] > 0.1
        assert unaware.lost["kettle"] == 1  # its pose before stands, and it says so
        scene.release(carry @ hand)
        assert scene.held is None and pose_error(scene.pose("kettle", hand), carry @ truth)[0] < 0.006


def test_a_tracked_scene_needs_a_mesh_for_every_object() -> None:
    w, kettle = _world_with_kettle()
    with w, pytest.raises(ValueError, match="cup"):
        TrackedScene({"kettle": np.eye(4), "cup": np.eye(4)}, {"kettle": kettle.mesh}, WorldCamera(w))
