"""The Franka driver over libfranka's real network protocol: franky-control against franky-sim (a MuJoCo Panda
that speaks the protocol) on loopback. The control loop drives the simulated arm through a short end-effector
trajectory under the safety layer; it must track the commands, refuse what leaves the workspace, and hold when
the stream stops."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from funcanon.robot.control import Command, ControlLoop
from funcanon.robot.franka import FrankaDriver
from funcanon.robot.safety import Limits, SafetyLayer
from tests.servers import franky_sim, franky_sim_address


class Recording(FrankaDriver):
    """The driver, keeping each command sent beside the pose measured at that moment."""

    def __init__(self, *args: object, **kw: object) -> None:
        super().__init__(*args, **kw)  # type: ignore[arg-type]
        self.log: list[tuple[np.ndarray, np.ndarray]] = []

    def command(self, position: np.ndarray, quat: np.ndarray) -> None:
        super().command(position, quat)
        self.log.append((np.array(position), self.pose()[0]))


@pytest.fixture(scope="module")
def host() -> Iterator[str]:
    with franky_sim(franky_sim_address()) as address:
        yield address


def test_a_closed_driver_lets_the_next_one_connect_while_it_is_still_referenced(host: str) -> None:
    """franky-sim, like the robot, serves one client at a time. A failed test's traceback keeps its driver alive;
    before close() let go of the connection, the next test's driver then waited to connect for ever."""
    first = FrankaDriver(host, realtime_ignore=True)
    first.close()
    connected: list[FrankaDriver] = []
    attempt = threading.Thread(target=lambda: connected.append(FrankaDriver(host, realtime_ignore=True)), daemon=True)
    attempt.start()
    attempt.join(30)
    assert connected, "the second driver could not connect while the first, closed, was still referenced"
    assert np.isfinite(connected[0].pose()[0]).all()
    connected[0].close()
    del first


# how far an arm held at its measured pose may still go: braking from 10 cm/s within 0.2 of the Panda's limits
# (about 2 mm), and the moments between the measurement and franky's new motion, longer on a loaded machine
# (5.5 mm once in a 17-minute `make test`, 12-22); an arm that travelled on along the stream went 4.8 cm
HELD_M = 0.01


def test_the_loop_drives_the_arm_under_the_safety_layer_and_holds_when_the_stream_stops(host: str) -> None:
    policy = os.sched_getscheduler(0)
    driver = Recording(host, realtime_ignore=True, dynamics_factor=0.2)
    assert os.sched_getscheduler(0) == policy  # libfranka made this thread real-time; the driver undid it
    start, quat = driver.pose()
    limits = Limits(workspace_min=tuple(start - 0.2), workspace_max=tuple(start + 0.2))  # type: ignore[arg-type]
    loop = ControlLoop(driver, SafetyLayer(limits), rate_hz=100, watchdog_ms=200).start()
    try:
        path = [Command(np.add(start, [0.0, 0.1 * k / 100, 0.0]), quat, False) for k in range(1, 101)]  # 10 cm in 1 s
        away = [Command(np.add(start, [0.5, 0.1, 0.0]), quat, False) for _ in range(5)]  # 50 cm out: outside the box
        loop.push(path + away)
        time.sleep(1.5)
        assert loop.closed_reason is None or loop.closed_reason.startswith("watchdog")
        time.sleep(0.5)  # the stream has stopped: the watchdog holds
        assert loop.closed_reason is not None and loop.closed_reason.startswith("watchdog")
        held_at = loop.last_sent()[:3, 3]  # the pose measured when the watchdog fired
        time.sleep(0.5)
        still = driver.pose()[0]
    finally:
        loop.stop()
        driver.close()
    assert loop.safety.counts["workspace"] == 5 and loop.stats.refused == 5
    assert np.linalg.norm(still - held_at) < HELD_M  # it holds where the watchdog stopped it (braking within limits)
    # never toward the refused commands (50 cm out in x), nor far past the stream's end: the arm settles 10.0 cm
    # out on a quiet machine, 10.0-10.2 with both cores busy, up to 11.0 on a slow spell (the re-planning comes late),
    # 13.6 once (12-21, a `make test` 16 % slower than the one before it); re-planning at the loop's 100 Hz, the
    # fault this bounds, overshoots to 19 cm
    assert still[1] - start[1] < 0.15 and abs(still[0] - start[0]) < 0.005
    commands = np.array([cmd for cmd, _ in driver.log[:100]])
    measured = np.array([m for _, m in driver.log[20:100]])
    # it follows the moving command (10 cm/s) as it comes, not after it: franky re-plans a jerk-limited motion every
    # 50 ms, so the arm trails by 0.15 to 0.3 s, more on a loaded machine (0.48 s once, on a slow spell: a bound of
    # 3 cm flaked there, 0.36 s in the run after); an arm that stood still during the stream would not have moved
    lag = [20 + k - int(np.argmin(np.linalg.norm(commands - m, axis=1))) for k, m in enumerate(measured)]
    assert np.linalg.norm(measured[-1] - measured[0]) > 0.04  # moved while the commands moved (8 cm)
    assert np.median(lag) / 100 < 0.6, lag


def test_the_estop_stops_the_arm_where_it_is_not_at_the_target_it_trails(host: str) -> None:
    """The arm trails a command moving at 15 cm/s by 1.3 to 5 cm here (less on a quiet machine); the e-stop holds
    the measured pose, so the arm stops where it was (within 0.3 mm in four runs) rather than travelling on to the
    last target sent (4.8 cm on, with the hold at the last pose sent, before the fix)."""
    driver = Recording(host, realtime_ignore=True, dynamics_factor=0.2)
    start, quat = driver.pose()
    limits = Limits(workspace_min=tuple(start - 0.2), workspace_max=tuple(start + 0.2))  # type: ignore[arg-type]
    loop = ControlLoop(driver, SafetyLayer(limits), rate_hz=100).start()
    try:
        loop.push([Command(np.add(start, [0.0, -0.15 * k / 100, 0.0]), quat, False) for k in range(1, 101)])
        time.sleep(0.5)
        last_target = driver.log[-1][0]  # the stream's latest command
        loop.estop()
        at_estop = driver.pose()[0]
        time.sleep(1.0)
        still = driver.pose()[0]
    finally:
        loop.stop()
        driver.close()
    assert np.linalg.norm(last_target - at_estop) > 0.008, (last_target, at_estop)  # it trailed, by more than the 5 mm
    # allowed below: an arm that went on to the last target would fail the next line
    assert np.linalg.norm(still - at_estop) < HELD_M, (still, at_estop)  # and stopped there, braking within limits
