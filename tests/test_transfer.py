"""Trajectory transfer between frames on hand-made poses (no simulator): the frame and translation forms, the
freedoms of symmetric frames and parallel grippers, and the way back from frames to the end effector."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from funcanon.geometry import matrix, observed_frame, rot6d, to_pose7
from funcanon.objects import make_object
from funcanon.schemas import GRIPPER
from funcanon.transfer import (
    Frame,
    approach_end,
    end_effector,
    express,
    flip,
    free_turns,
    gripper_flips,
    held_poses,
    object_frame,
    transfer,
)


def _pose(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    return np.array([x, y, z, *Rotation.from_euler("z", yaw).as_quat()])


def _line(n: int = 12) -> np.ndarray:
    """A TCP coming down onto a point 5 cm off an object at the origin, pointing down."""
    down = Rotation.from_euler("x", np.pi).as_quat()
    return np.array([[0.05, 0.0, 0.3 - 0.02 * k, *down] for k in range(n)])


def test_frame_form_carries_the_relative_pose_to_a_moved_object() -> None:
    tcp = _line()
    obj = np.tile(_pose(0, 0, 0, 0.0), (len(tcp), 1))
    frame = Frame(matrix(np.array([0.05, 0.0, 0.05]), Rotation.identity().as_quat()))
    st = express("grasp", GRIPPER, "mug", tcp, None, obj, Frame.identity(), frame, np.zeros(len(tcp), bool))
    moved = matrix(np.array([0.3, -0.2, 0.0]), Rotation.from_euler("z", 1.0).as_quat())
    out = transfer(st, moved @ frame.matrix, target_symmetric=False)
    expected = moved @ matrix(tcp[:, :3].T[:, 0], tcp[0, 3:])  # the first pose, moved with the object
    assert np.allclose(out[0], expected, atol=1e-9)
    # the relative pose is the same in both: what the policy learns does not depend on where the object is
    assert np.allclose(np.linalg.inv(moved @ frame.matrix) @ out, st.relative, atol=1e-9)


def test_translation_form_moves_by_the_functional_points_and_keeps_orientations() -> None:
    tcp = _line()
    obj = np.tile(_pose(0, 0, 0, 0.0), (len(tcp), 1))
    st = express("grasp", GRIPPER, "mug", tcp, None, obj, Frame.identity(), Frame.identity(), np.zeros(len(tcp), bool))
    target = matrix(np.array([0.3, -0.2, 0.0]), Rotation.from_euler("z", 1.0).as_quat())
    out = transfer(st, target, target_symmetric=False, form="translation")
    assert np.allclose(out[:, :3, 3], tcp[:, :3] + [0.3, -0.2, 0.0])
    assert np.allclose(out[:, :3, :3], st.actor_world[:, :3, :3])
    with pytest.raises(ValueError, match="unknown transfer form"):
        transfer(st, target, False, form="teleport")


def test_symmetric_frames_keep_the_source_heading_and_may_turn() -> None:
    tcp = _line()
    obj = np.tile(_pose(0.1, 0, 0, 0.4), (len(tcp), 1))
    sym = Frame(np.eye(4), symmetric=True)
    st = express("pour", GRIPPER, "bowl", tcp, None, obj, Frame.identity(), sym, np.zeros(len(tcp), bool))
    target = matrix(np.array([-0.2, 0.1, 0.0]), Rotation.from_euler("z", -2.0).as_quat())  # any yaw: it is free
    out = transfer(st, target, target_symmetric=True)
    assert np.allclose(out[:, :3, 3] - [-0.2, 0.1, 0.0], tcp[:, :3] - [0.1, 0, 0], atol=1e-9)
    turned = transfer(st, target, target_symmetric=True, turn=np.pi / 2)
    d0, d1 = out[0, :2, 3] - [-0.2, 0.1], turned[0, :2, 3] - [-0.2, 0.1]
    assert np.isclose(np.linalg.norm(d0), np.linalg.norm(d1)) and abs(float(d0 @ d1)) < 1e-9
    assert free_turns(st, True)[0] == 0.0 and len(free_turns(st, True)) == 12
    assert free_turns(st, False) == [0.0] and free_turns(st, True, form="translation") == [0.0]


def test_the_policy_reads_a_symmetric_frame_at_world_heading_zero() -> None:
    frames = [matrix(np.array([0.1, -0.2, 0.05]), Rotation.from_euler("z", yaw).as_quat()) for yaw in (0.3, -2.0)]
    seen = [observed_frame(f, symmetric=True) for f in frames]
    assert np.allclose(seen[0], seen[1]) and np.allclose(seen[0][:3, :3], np.eye(3))  # however the cup stands
    assert np.allclose(seen[0][:3, 3], [0.1, -0.2, 0.05])
    assert np.allclose(observed_frame(frames[1], symmetric=False), frames[1])  # a mug's yaw is its handle's


def test_a_parallel_gripper_may_flip() -> None:
    tcp = np.stack([matrix(np.array([0.1, 0.0, 0.2]), Rotation.from_euler("x", np.pi).as_quat())])
    flipped = flip(tcp, np.pi)
    assert np.allclose(flipped[0, :3, 3], tcp[0, :3, 3]) and np.allclose(flipped[0, :3, 2], tcp[0, :3, 2])
    assert np.allclose(flipped[0, :3, 0], -tcp[0, :3, 0])
    assert gripper_flips(GRIPPER) == [0.0, np.pi] and gripper_flips("mug") == [0.0]


def test_end_effector_inverts_the_held_actor_frame() -> None:
    n = 6
    actor = np.array([_pose(0.02 * k, 0, 0.2, 0.1 * k) for k in range(n)])
    grasp = matrix(np.array([0.06, 0.0, 0.1]), Rotation.from_euler("x", np.pi).as_quat())
    ee = to_pose7(np.array([matrix(a[:3], a[3:]) @ grasp for a in actor]))
    spout = Frame(matrix(np.array([-0.08, 0.0, 0.1]), Rotation.from_euler("z", np.pi).as_quat()))
    obj = np.tile(_pose(0.3, 0, 0, 0), (n, 1))
    st = express("pour", "kettle", "bowl", ee, actor, obj, spout, Frame.identity(), np.ones(n, bool))
    back = end_effector(st.actor_world, "kettle", spout, grasp)
    assert np.allclose(to_pose7(back)[:, :3], ee[:, :3], atol=1e-9)
    # the actor as the commands put it, through the grasp measured at the first frame
    assert np.allclose(held_poses(ee, ee, actor)[:, :3, 3], actor[:, :3], atol=1e-9)
    with pytest.raises(ValueError, match="grasp transform"):
        end_effector(st.actor_world, "kettle", spout, None)


def test_approach_ends_near_the_closest_point() -> None:
    tcp = np.array([[0.5 - 0.05 * k, 0.0, 0.2, 0, 0, 0, 1] for k in range(11)])
    obj = np.tile(_pose(0, 0, 0, 0), (11, 1))
    st = express("grasp", GRIPPER, "mug", tcp, None, obj, Frame.identity(), Frame.identity(), np.zeros(11, bool))
    assert approach_end(st, radius=0.075) == 9  # 0.05 m away: within 0.075 m of the closest (0.0)


def test_rot6d_is_position_and_two_columns() -> None:
    m = matrix(np.array([1.0, 2.0, 3.0]), Rotation.from_euler("z", 0.3).as_quat())
    v = rot6d(m[None])[0]
    assert np.allclose(v[:3], [1, 2, 3]) and np.allclose(v[3:6], m[:3, 0]) and np.allclose(v[6:], m[:3, 1])


def test_object_frames_by_variant() -> None:
    mug = make_object("mug", 0)
    raw = object_frame(mug.mesh, "mug", "grasp", "passive", "raw")
    assert np.allclose(raw.matrix, np.eye(4)) and not raw.symmetric
    functional = object_frame(mug.mesh, "mug", "grasp", "passive", "functional")
    handle = mug.mesh.triangles_center[mug.labels == "handle"].mean(axis=0)
    assert np.linalg.norm(functional.matrix[:3, 3] - handle) < 0.02  # on the handle
    geom = object_frame(mug.mesh, "mug", "grasp", "passive", "geom-only")
    assert not np.allclose(geom.matrix, functional.matrix)
    with pytest.raises(ValueError, match="unknown frame variant"):
        object_frame(mug.mesh, "mug", "grasp", "passive", "magic")
