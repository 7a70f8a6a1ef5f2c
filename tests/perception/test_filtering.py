"""The tracked poses' filter: noise shrinks by the window's square root, a held object follows the hand at once."""

from __future__ import annotations

import inspect

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from funcanon.cli import evaluate
from funcanon.perception.filtering import DEFAULT_WINDOW, PoseFilter, mean_pose


def pose(position: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    m[:3, 3] = position
    return m


def noisy(m: np.ndarray, rng: np.random.Generator, sigma_m: float = 0.005, sigma_deg: float = 3.0) -> np.ndarray:
    """A reading as the ground-truth tracker makes one: rotation noise on the left, position noise added."""
    out = m.copy()
    out[:3, :3] = Rotation.from_rotvec(rng.normal(0, np.radians(sigma_deg), 3)).as_matrix() @ m[:3, :3]
    out[:3, 3] += rng.normal(0, sigma_m, 3)
    return out


def errors(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Position (m) and rotation (deg) between two poses."""
    rot = Rotation.from_matrix(a[:3, :3].T @ b[:3, :3]).magnitude()
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3])), float(np.degrees(rot))


def test_an_object_on_the_table_is_read_with_a_third_of_the_noise() -> None:
    rng = np.random.default_rng(0)
    true = pose(np.array([0.4, -0.1, 0.05]), np.array([0.0, 0.0, 1.2]))
    f = PoseFilter()
    raw, smooth = [], []
    for k in range(400):
        reading = noisy(true, rng)
        out = f(reading)
        if k >= DEFAULT_WINDOW:  # a full window
            raw.append(errors(reading, true))
            smooth.append(errors(out, true))
    raw_p, raw_r = np.sqrt(np.mean(np.square(raw), axis=0))
    sm_p, sm_r = np.sqrt(np.mean(np.square(smooth), axis=0))
    # the mean of 10 independent readings: 1/sqrt(10) = 0.32 of the noise
    assert 0.25 < sm_p / raw_p < 0.4 and 0.25 < sm_r / raw_r < 0.4


def test_a_held_object_follows_the_hand_without_lag() -> None:
    # the object is fixed in the hand while the hand moves 2 cm and turns 3 degrees a reading: averaged in the
    # hand's frame the filter follows at once (a mean in the world's frame would trail by half the window)
    in_hand = pose(np.array([0.0, 0.02, 0.1]), np.array([0.3, 0.0, 0.0]))
    f = PoseFilter()
    for k in range(30):
        hand = pose(np.array([0.3 + 0.02 * k, 0.0, 0.3]), np.array([0.0, np.radians(3 * k), 0.0]))
        out = f(hand @ in_hand, hand)
        p, r = errors(out, hand @ in_hand)
        assert p < 1e-12 and r < 1e-6


def test_a_grasp_starts_the_window_again() -> None:
    f = PoseFilter()
    on_table = pose(np.array([0.4, 0.0, 0.05]), np.zeros(3))
    for _ in range(5):
        f(on_table)
    hand = pose(np.array([0.4, 0.0, 0.2]), np.zeros(3))
    lifted = pose(np.array([0.4, 0.0, 0.15]), np.zeros(3))
    np.testing.assert_allclose(f(lifted, hand), lifted, atol=1e-12)  # no reading from the table mixed in
    np.testing.assert_allclose(f(on_table), on_table, atol=1e-12)  # and none from the hand after the release


def test_a_window_of_one_passes_readings_through_and_none_is_refused() -> None:
    rng = np.random.default_rng(1)
    f = PoseFilter(1)
    for _ in range(3):
        reading = noisy(np.eye(4), rng)
        assert np.array_equal(f(reading), reading)
    with pytest.raises(ValueError, match="at least 1"):
        PoseFilter(0)


def test_mean_pose_of_one_pose_is_that_pose() -> None:
    m = pose(np.array([0.1, 0.2, 0.3]), np.array([0.4, -0.5, 0.6]))
    np.testing.assert_allclose(mean_pose(np.stack([m, m, m])), m, atol=1e-12)


def test_eval_filters_as_the_executor_does_by_default() -> None:
    assert inspect.signature(evaluate).parameters["filter_window"].default == DEFAULT_WINDOW
