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


def test_a_spouted_vessel_pours_through_its_outlet_a_rimmed_one_over_its_rim() -> None:
    from funcanon.sim.experts import handle_grasp, lip_spout, pour_lips

    kettle, mug, pitcher = make_object("kettle", 0), make_object("mug", 0), make_object("pitcher", 0)
    lips = pour_lips(kettle, handle_grasp(kettle).direction)
    assert len(lips) == 1 and np.allclose(lips[0][0], kettle.outlet)
    assert len(pour_lips(mug, handle_grasp(mug).direction)) == 3 and mug.outlet is None
    assert lip_spout(pitcher) and not lip_spout(kettle) and not lip_spout(make_object("teapot", 0))


def test_a_spouted_pour_stops_where_the_liquid_leaves_the_inlet() -> None:
    """Tipped past its limit, a teapot's liquid gathers in its belly, away from the spout's inlet."""
    from funcanon.sim.experts import SPOUT_REACH, PourPlan

    teapot = make_object("teapot", 14)
    cavity = teapot.mesh.vertices[np.unique(teapot.mesh.faces[teapot.labels == "interior"])]
    rim = teapot.mesh.vertices[np.unique(teapot.mesh.faces[teapot.labels == "rim"])]
    heading = teapot.outlet[:2] - np.asarray(teapot.axis_xy)
    axis = np.array([-heading[1], heading[0], 0.0]) / np.linalg.norm(heading)
    plan = PourPlan(Rotation.identity(), axis, 1.0, teapot.outlet, cavity, np.zeros(2), np.zeros(2), 0.05, 0.1,
                    cavity)
    reach = float(teapot.params["spout_r0"]) + SPOUT_REACH
    limit = plan.spout_limit(rim, teapot.inlet, reach, np.radians(160.0))
    assert np.radians(60.0) < limit < np.radians(95.0)
    for theta, near in ((limit - np.radians(3.0), True), (limit + np.radians(3.0), False)):
        turned = plan.rotation(theta).apply(cavity)
        lowest = cavity[int(np.argmin(turned[:, 2]))]
        assert (np.linalg.norm(lowest - teapot.inlet) <= reach) == near
