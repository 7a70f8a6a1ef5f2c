"""The ground-truth tracker (funcanon.perception.ground_truth) on a sim's true pose: exact without noise, noise of
the configured size, dropped frames, clear errors."""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from funcanon.objects import make_object
from funcanon.perception.ground_truth import GroundTruthTracker
from funcanon.rollout.world import Trackers
from funcanon.sim.world import World, true_pose


@pytest.fixture(scope="module")
def world() -> World:
    w = World(seed=0)
    w.add_object("can", make_object("can", 1), (0.1, 0.05), yaw=0.3)
    w.step(60)
    return w


def test_exact_without_noise(world: World) -> None:
    t = GroundTruthTracker(partial(true_pose, world, "can"))
    pose = t.register()
    pos, quat = world.pose("can")
    assert np.allclose(pose[:3, 3], pos)
    assert (Rotation.from_matrix(pose[:3, :3]) * Rotation.from_quat(quat).inv()).magnitude() < 1e-6


def test_noise_has_the_configured_size(world: World) -> None:
    t = GroundTruthTracker(partial(true_pose, world, "can"), position_sigma=0.002, rotation_sigma_deg=2.0, seed=1)
    t.register()
    true_pos, true_quat = world.pose("can")
    poses = [t.track() for _ in range(2000)]
    err = np.array([p[:3, 3] - true_pos for p in poses])
    assert np.std(err) == pytest.approx(0.002, rel=0.1)
    ang = [np.degrees((Rotation.from_matrix(p[:3, :3]) * Rotation.from_quat(true_quat).inv()).magnitude())
           for p in poses]
    assert np.sqrt(np.mean(np.square(ang)) / 3) == pytest.approx(2.0, rel=0.1)


def test_dropped_frames_repeat_the_last_pose(world: World) -> None:
    t = GroundTruthTracker(partial(true_pose, world, "can"), position_sigma=0.001, drop_rate=0.3, seed=2)
    last = t.register()
    drops = 0
    for _ in range(1000):
        pose = t.track()
        if t.dropped:
            drops += 1
            assert np.array_equal(pose, last)
        last = pose
    assert drops / 1000 == pytest.approx(0.3, abs=0.05)


def test_errors(world: World) -> None:
    with pytest.raises(KeyError, match="no object named"):
        Trackers(world, ["ghost"], "ground_truth", 0.0, 0.0, 0, {})
    with pytest.raises(ValueError, match="drop_rate"):
        GroundTruthTracker(partial(true_pose, world, "can"), drop_rate=1.0)
    with pytest.raises(RuntimeError, match="register"):
        GroundTruthTracker(partial(true_pose, world, "can")).track()
