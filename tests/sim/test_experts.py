"""The scripted experts' grasp choice: a round object is grasped the same way whatever its yaw, a long one across
its narrowest direction."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from funcanon.objects import make_object
from funcanon.sim.experts import closing_direction, grasp_closing, top_down
from funcanon.sim.world import World


def _hand_for(category: str, yaw: float) -> Rotation:
    obj = make_object(category, 0)
    with World(seed=0) as world:
        world.add_object(category, obj, (0.05, 0.1), yaw=yaw)
        return top_down(world, category, grasp_closing(obj))


def test_a_round_object_is_grasped_facing_from_the_robot_whatever_its_yaw() -> None:
    assert grasp_closing(make_object("can", 0)) is None
    hands = [_hand_for("can", yaw) for yaw in (-2.0, 0.3, 1.7)]
    for h in hands[1:]:
        assert (h * hands[0].inv()).magnitude() < 1e-6  # the body's yaw, which a round cloud does not show, is ignored


def test_a_long_object_is_grasped_across_its_narrowest_direction_as_it_turns() -> None:
    box = make_object("box", 0)
    closing = grasp_closing(box)
    assert closing is not None and np.allclose(closing, closing_direction(box))
    a, b = _hand_for("box", 0.0), _hand_for("box", 0.6)
    turn = (b * a.inv()).as_rotvec()
    assert abs(abs(turn[2]) - 0.6) < 1e-6 or abs(abs(turn[2]) - (np.pi - 0.6)) < 1e-6  # it turned with the box
