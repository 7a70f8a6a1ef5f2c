"""The safety layer: every refusal has its reason and its count; speeds stay within the Panda's limits."""

from __future__ import annotations

import numpy as np
import pytest

from funcanon.robot.safety import Limits, SafetyLayer

UP = np.array([1.0, 0.0, 0.0, 0.0])  # gripper pointing down (x, y, z, w)


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def layer(**kw: object) -> tuple[SafetyLayer, Clock]:
    clock = Clock()
    s = SafetyLayer(clock=clock, **kw)  # type: ignore[arg-type]
    s.reset(np.array([0.0, 0.0, 0.3]), UP)
    return s, clock


@pytest.mark.parametrize(("position", "quat", "reason"), [
    ([np.nan, 0.0, 0.3], UP, "invalid"), ([0.0, 0.0, 0.3], [0.0, 0.0, 0.0, 0.0], "invalid"),
    ([0.0, np.inf, 0.3], UP, "invalid"), ([2.0, 0.0, 0.3], UP, "workspace"), ([0.0, 0.0, -0.1], UP, "workspace"),
])
def test_bad_commands_are_refused_with_a_reason(position: list[float], quat: np.ndarray, reason: str) -> None:
    s, _ = layer()
    v = s.check(np.array(position), np.asarray(quat))
    assert not v.ok and v.reason is not None and v.reason.startswith(reason) and s.counts[reason] == 1


def test_unreachable_poses_are_refused() -> None:
    s, _ = layer(reachable=lambda p, q: bool(p[2] > 0.1))
    assert not s.check(np.array([0.1, 0.0, 0.05]), UP).ok and s.counts["unreachable"] == 1
    assert s.check(np.array([0.0, 0.0, 0.3]), UP).ok


def test_a_jump_is_slowed_to_the_velocity_and_acceleration_limits() -> None:
    s, clock = layer()
    lim = Limits()
    last = np.array([0.0, 0.0, 0.3])
    speeds = []
    for _ in range(200):
        clock.t += 0.01
        v = s.check(np.array([0.4, 0.0, 0.3]), UP)  # 40 cm away: far too fast in one cycle
        assert v.ok and v.position is not None
        speeds.append(np.linalg.norm(v.position - last) / 0.01)
        last = v.position
    assert max(speeds) <= lim.max_velocity + 1e-9
    assert max(np.abs(np.diff([0.0, *speeds]))) / 0.01 <= lim.max_acceleration + 1e-6
    assert np.allclose(last, [0.4, 0.0, 0.3], atol=1e-6)  # it gets there
    assert s.counts["rate_limited_velocity"] > 0 and s.counts["rate_limited_acceleration"] > 0


def test_a_fast_turn_is_slowed_to_the_rotational_limit() -> None:
    from scipy.spatial.transform import Rotation

    s, clock = layer()
    clock.t += 0.01
    turned = (Rotation.from_quat(UP) * Rotation.from_euler("z", 1.0)).as_quat()
    v = s.check(np.array([0.0, 0.0, 0.3]), turned)
    angle = (Rotation.from_quat(UP).inv() * Rotation.from_quat(v.quat)).magnitude()
    assert v.limited and angle <= Limits().max_rotational_acceleration * 0.01 ** 2 + 1e-9


def test_the_estop_latches_until_released() -> None:
    s, clock = layer()
    s.engage_estop()
    for _ in range(3):
        clock.t += 0.01
        assert not s.check(np.array([0.0, 0.0, 0.3]), UP).ok
    assert s.counts["estop"] == 4  # engaged once, three refusals
    s.release_estop()
    clock.t += 0.01
    assert s.check(np.array([0.0, 0.0, 0.3]), UP).ok
