"""The PyBullet world: IK reach, constraint grasp and release, hollow containers that hold particles."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
import trimesh

from funcanon.objects import make_object
from funcanon.sim.cavity import fraction_inside, pour_liquid
from funcanon.sim.world import FINGERS, World


@pytest.fixture
def world() -> Iterator[World]:
    w = World(seed=0)
    yield w
    w.close()


def test_pick_lift_release(world: World) -> None:
    can = make_object("can", 1)
    world.add_object("can", can, (0.0, 0.0))
    world.step(60)
    h = float(can.mesh.bounds[1, 2])
    assert world.move_to(np.array([0.0, 0.0, h + 0.10]))
    world.move_to(np.array([0.0, 0.0, 0.6 * h]))
    world.command_gripper(True)
    world.step(120)
    assert world.held() == "can"  # both fingers touch: attached
    world.move_to(np.array([0.0, 0.0, h + 0.15]))
    assert world.pose("can")[0][2] > 0.1  # it came up with the gripper
    world.command_gripper(False)
    world.step(240)
    assert world.held() is None and world.pose("can")[0][2] < 0.02  # released, it fell back to the table


def test_held_objects_do_not_collide_with_the_fingers_until_they_clear_it(world: World) -> None:
    """While the constraint holds an object its finger contacts are off (they only fought the constraint); after
    release they come back once the fingers have left it, so the same object can be grasped again."""
    import pybullet as pb

    can = make_object("can", 11)  # 6.6 cm: room for the open fingers on either side
    world.add_object("can", can, (0.0, 0.0))
    world.step(60)
    h = float(can.mesh.bounds[1, 2])
    world.move_to(np.array([0.0, 0.0, h + 0.10]))
    world.move_to(np.array([0.0, 0.0, 0.6 * h]))
    world.command_gripper(True)
    world.step(120)
    uid = world.bodies["can"].uid
    assert world.held() == "can"
    assert not any(pb.getContactPoints(world.robot, uid, f, physicsClientId=world.client) for f in FINGERS)
    assert world.gripper_opening() > 0.06  # the fingers stay where they touched it, not closed through it
    world.command_gripper(False)
    world.step(120)
    world.command_gripper(True)
    world.step(120)
    assert world.held() == "can"  # the fingers touch it again: contacts are back


def test_closing_on_nothing_holds_nothing(world: World) -> None:
    world.add_object("can", make_object("can", 1), (0.3, 0.3))
    world.command_gripper(True)
    world.step(120)
    assert world.held() is None


def test_hollow_cup_holds_particles(world: World) -> None:
    cup = make_object("cup", 0)
    world.add_object("cup", cup, (0.1, 0.1))
    cavity = pour_liquid(world, "cup", cup, 20, radius=0.005)
    world.step(360)
    assert fraction_inside(world, "cup", cavity) == 1.0
    assert np.all(world.particle_positions()[:, 2] > 0.0)  # none fell through the floor


def test_bad_pose_targets_are_refused(world: World) -> None:
    with pytest.raises(ValueError, match="finite"):
        world.command_pose(np.array([np.nan, 0.0, 0.3]))
    with pytest.raises(ValueError, match="quaternion"):
        world.command_pose(np.array([0.0, 0.0, 0.3]), np.zeros(4))
    with pytest.raises(ValueError, match="already in the world"):
        world.add_object("a", make_object("can", 0), (0, 0))
        world.add_object("a", make_object("can", 0), (0, 0))


def test_deterministic_for_a_seed() -> None:
    finals = []
    for _ in range(2):
        with World(seed=3) as w:
            cup = make_object("cup", 1)
            w.add_object("cup", cup, (0.05, -0.1), yaw=0.4)
            pour_liquid(w, "cup", cup, 10, radius=0.005)
            w.step(200)
            finals.append(np.concatenate([w.pose("cup")[0], w.ee_pose()[0]]))
    assert np.allclose(finals[0], finals[1])


def test_a_users_mesh_gets_convex_parts_from_vhacd(world: World) -> None:
    from funcanon.objects import normalize

    box = normalize(trimesh.creation.box(extents=[0.05, 0.05, 0.08]), "box")
    world.add_object("box", box, (0.1, -0.1))
    world.step(120)
    assert abs(world.pose("box")[0][2]) < 0.01  # resting on the table, not through it
