"""DART pushes: the arm sent off its commands and let go, the pushed frames marked in the recording, the scene
drawn as without pushes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from funcanon.sim.disturbance import Disturbance
from funcanon.sim.tasks import run_episode
from funcanon.sim.world import DOWN, World


def test_a_push_sends_the_arm_off_its_command_until_it_is_let_go() -> None:
    with World(seed=0) as world:
        target = np.array([0.0, 0.1, 0.3])
        assert world.move_to(target)
        world.push(np.array([0.03, 0.0, -0.02, 0.0, 0.0, 0.0]))
        world.step(120)
        assert world.pushed
        assert np.allclose(world.ee_pose()[0], target + np.array([0.03, 0.0, -0.02]), atol=0.005)
        assert np.allclose(world.commanded_pose()[:3], target)  # the command is what was asked, not the push
        world.push(None)
        world.step(120)
        assert not world.pushed and np.allclose(world.ee_pose()[0], target, atol=0.005)
        turn = np.radians(10.0)
        world.push(np.array([0.0, 0.0, 0.0, 0.0, 0.0, turn]))
        world.step(120)
        twist = (Rotation.from_quat(world.ee_pose()[1]) * DOWN.inv()).magnitude()
        assert twist == pytest.approx(turn, abs=np.radians(1.5))
        for bad in (np.zeros(5), np.array([np.nan, 0, 0, 0, 0, 0])):
            with pytest.raises(ValueError, match="6 finite values"):
                world.push(bad)


def test_pushed_frames_are_marked_and_the_scene_stays_the_seeds() -> None:
    plain = run_episode("put_in", "pose", 3, split="train", demo=True)
    pushed = run_episode("put_in", "pose", 3, split="train", demo=True, disturb=Disturbance(0.02, 4.0))
    again = run_episode("put_in", "pose", 3, split="train", demo=True, disturb=Disturbance(0.02, 4.0))
    assert pushed.success and pushed.instances == plain.instances
    assert plain.demonstration is not None and pushed.demonstration is not None and again.demonstration is not None
    assert not any(plain.demonstration.pushed)
    marks = np.asarray(pushed.demonstration.pushed)
    assert len(marks) == len(pushed.demonstration) and 0 < marks.sum() < 0.3 * len(marks)
    assert marks.tolist() == again.demonstration.pushed  # drawn for the seed
    ee, command = np.asarray(pushed.demonstration.ee), np.asarray(pushed.demonstration.ee_command)
    off = np.linalg.norm(ee[:, :3] - command[:, :3], axis=1)
    assert np.median(off[marks]) > 2 * np.median(off[~marks])  # pushed frames lie off the commands


@pytest.mark.parametrize("kwargs", [{"position_m": -0.01}, {"position_m": 0.01, "every_s": (2.0, 1.0)},
                                    {"position_m": 0.01, "duration_s": (0.0, 0.2)}])
def test_a_disturbance_of_no_sense_is_refused(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError, match="disturbance"):
        Disturbance(**kwargs)  # type: ignore[arg-type]
