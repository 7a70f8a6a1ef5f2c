"""The control loop on a driver that records what it was sent: pacing, holding, the watchdog and the e-stop."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from funcanon.geometry import matrix, relative_pose
from funcanon.robot.control import (
    Command,
    ControlLoop,
    StepObserver,
    StreamClosed,
    chunk_start,
    chunk_targets,
    close_on_arrival,
    interpolate,
)
from funcanon.robot.safety import SafetyLayer

DOWN = np.array([1.0, 0.0, 0.0, 0.0])


class Recorder:
    """A driver that keeps every command with its time; its arm reaches a command `lag` cycles after it."""

    def __init__(self, lag: int = 0) -> None:
        self.sent: list[tuple[float, np.ndarray]] = []
        self.grippers: list[bool] = []
        self.lag = lag
        self.lock = threading.Lock()

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        with self.lock:
            reached = [np.array([0.0, 0.0, 0.3])] + [p for _, p in self.sent]
            return reached[max(0, len(reached) - 1 - self.lag)].copy(), DOWN

    def command(self, position: np.ndarray, quat: np.ndarray) -> None:
        with self.lock:
            self.sent.append((time.monotonic(), np.array(position)))

    def hold(self) -> tuple[np.ndarray, np.ndarray]:
        p, q = self.pose()
        self.command(p, q)
        return p, q

    def gripper(self, closed: bool) -> None:
        self.grippers.append(closed)

    def tick(self) -> None:
        pass


def test_chunk_targets_invert_the_relative_pose() -> None:
    o = matrix(np.array([0.1, -0.2, 0.0]), np.array([0.0, 0.0, 0.38268343, 0.92387953]))
    a = matrix(np.array([0.15, -0.1, 0.2]), DOWN)
    target = chunk_targets(o, relative_pose(o, a)[None])[0]
    assert np.allclose(target, a, atol=1e-9)
    actor_frame, grasp = matrix(np.array([0.0, 0.05, 0.1]), np.array([0, 0, 0, 1.0])), np.eye(4)
    with pytest.raises(ValueError, match="grasp"):
        chunk_targets(o, relative_pose(o, a)[None], actor_frame)
    held = chunk_targets(o, relative_pose(o, a)[None], actor_frame, grasp)[0]
    assert np.allclose(held, a @ np.linalg.inv(actor_frame), atol=1e-9)


def test_the_step_observer_reads_frames_from_any_source_as_the_checkpoint_learnt_them() -> None:
    """What the gateway feeds it from a driver's poses: the relative pose of the actor's frame in the object's,
    the history padded back with the oldest, a symmetric frame's yaw read at world heading 0 when told so."""
    o_frame = matrix(np.array([0.0, 0.0, 0.08]), np.array([0.0, 0.0, 0.0, 1.0]))
    a_frame = matrix(np.array([0.03, 0.0, 0.1]), np.array([0.0, 0.0, 0.0, 1.0]))
    actor = matrix(np.array([0.2, 0.1, 0.25]), DOWN)
    seen = {}
    for yaw in (0.0, 2.0):
        body = matrix(np.array([0.1, -0.1, 0.0]), Rotation.from_euler("z", yaw).as_quat())
        for free in (False, True):
            observer = StepObserver(lambda b=body: (b, actor), o_frame, a_frame, horizon=3, free_yaw=free)
            poses = observer.poses()
            assert poses.shape == (3, 9) and np.allclose(poses[0], poses[2])  # one observation, padded
            seen[yaw, free] = poses[-1]
    body0 = matrix(np.array([0.1, -0.1, 0.0]), np.array([0.0, 0.0, 0.0, 1.0]))
    assert np.allclose(seen[0.0, False], relative_pose(body0 @ o_frame, actor @ a_frame), atol=1e-9)
    assert np.allclose(seen[0.0, True], seen[2.0, True], atol=1e-9)  # the cup's turn does not show
    assert not np.allclose(seen[0.0, False], seen[2.0, False], atol=1e-3)  # read at the body's yaw, it does


def test_a_grasps_close_waits_for_the_parts_last_pose() -> None:
    closing = np.array([False, False, True, True, True])
    assert close_on_arrival(closing, gripper_closed=False).tolist() == [False, False, False, False, True]
    assert close_on_arrival(closing, gripper_closed=True).tolist() == closing.tolist()  # held: nothing to put off
    reopening = np.array([False, True, True, False])
    assert close_on_arrival(reopening, gripper_closed=False).tolist() == reopening.tolist()
    assert not close_on_arrival(np.zeros(3, dtype=bool), gripper_closed=False).any()
    assert close_on_arrival(np.zeros(0, dtype=bool), gripper_closed=False).size == 0


def test_interpolate_spans_each_target() -> None:
    targets = np.stack([matrix(np.array([0.1 * k, 0.0, 0.3]), DOWN) for k in (1, 2)])
    cmds = interpolate(matrix(np.array([0.0, 0.0, 0.3]), DOWN), targets, [False, True], 4)
    assert len(cmds) == 8 and np.allclose(cmds[3].position, [0.1, 0.0, 0.3]) and cmds[-1].closed
    assert np.allclose(cmds[1].position, [0.05, 0.0, 0.3])


def test_interpolate_reaches_the_first_target_in_its_own_number_of_commands() -> None:
    """A first target due sooner than a whole span (the chunk came late): `first` commands to it, then `substeps`
    a target, the gripper held over each span as before."""
    targets = np.stack([matrix(np.array([0.1 * k, 0.0, 0.3]), DOWN) for k in (1, 2)])
    cmds = interpolate(matrix(np.array([0.0, 0.0, 0.3]), DOWN), targets, [False, True], 4, first=2)
    assert len(cmds) == 6 and [c.closed for c in cmds] == [False, False, True, True, True, True]
    assert np.allclose([c.position[0] for c in cmds], [0.05, 0.1, 0.125, 0.15, 0.175, 0.2])


def test_a_chunk_starts_at_the_first_pose_not_yet_due_and_reaches_it_when_due() -> None:
    """Pose k of a chunk is due (k + 1) / 10 s after the observation (10 Hz poses, 100 Hz commands)."""
    assert chunk_start(0.0, 8, 10.0, 100.0) == (0, 10)  # the robot held still: nothing is due yet
    assert chunk_start(0.05, 8, 10.0, 100.0) == (0, 5)  # half a pose's span gone: the first pose in 5 commands
    assert chunk_start(0.3, 8, 10.0, 100.0) == (3, 10)  # three due and skipped (no float shortfall at 0.3 s)
    assert chunk_start(0.27, 8, 10.0, 100.0) == (2, 3)
    assert chunk_start(2.0, 8, 10.0, 100.0) == (7, 1)  # very late: the part's last pose, at once


def test_interpolate_slerps_rotation_within_each_span() -> None:
    turn = Rotation.from_euler("z", [[90], [180]], degrees=True)
    targets = np.stack([matrix(np.zeros(3), q) for q in turn.as_quat()])
    cmds = interpolate(np.eye(4), targets, [False, False], 2)
    angles = [Rotation.from_quat(c.quat).as_euler("xyz", degrees=True)[2] for c in cmds]
    assert np.allclose(np.abs(angles), [45, 90, 135, 180], atol=1e-6)


def test_the_loop_paces_sends_the_stream_then_holds_and_the_watchdog_closes_it() -> None:
    driver = Recorder()
    loop = ControlLoop(driver, SafetyLayer(), rate_hz=100, watchdog_ms=200).start()
    try:
        loop.push([Command(np.array([0.0, 0.001 * k, 0.3]), DOWN, False) for k in range(1, 31)])
        time.sleep(0.8)  # 30 commands (0.3 s), then holds, and at 0.5 s the watchdog
        assert loop.closed_reason is not None and loop.closed_reason.startswith("watchdog")
        with pytest.raises(StreamClosed, match="watchdog"):
            loop.push([Command(np.array([0.0, 0.0, 0.3]), DOWN, False)])
    finally:
        loop.stop()
    times = np.array([t for t, _ in driver.sent])
    assert loop.stats.commands_from_stream == 30 and loop.stats.holds > 20
    assert 0.007 < np.median(np.diff(times)) < 0.013  # 100 Hz
    assert np.allclose(driver.sent[-1][1], [0.0, 0.03, 0.3])  # holding the last pose, never silent
    assert loop.stats.watchdog_hold_ms is not None and loop.stats.watchdog_hold_ms <= 30  # a cycle or two


def test_the_estop_holds_within_a_cycle_and_refuses_what_follows() -> None:
    driver = Recorder()
    loop = ControlLoop(driver, SafetyLayer(), rate_hz=100).start()
    try:
        loop.push([Command(np.array([0.0, 0.001 * k, 0.3]), DOWN, False) for k in range(1, 200)])
        time.sleep(0.2)
        loop.estop()
        stopped_at = driver.sent[-1][1].copy()
        time.sleep(0.1)
        with pytest.raises(StreamClosed, match="e-stop"):
            loop.push([Command(np.array([0.0, 0.1, 0.3]), DOWN, False)])
    finally:
        loop.stop()
    assert loop.stats.estop_ms is not None and loop.stats.estop_ms <= 30  # a cycle or two
    after = [p for _, p in driver.sent[-5:]]
    assert all(np.allclose(p, after[0]) for p in after)  # holding
    assert np.linalg.norm(after[0] - stopped_at) <= 0.002  # at most one more cycle of motion
    assert loop.safety.estopped


def test_the_estop_holds_where_a_lagging_arm_is_not_where_it_was_last_sent() -> None:
    """A real arm trails its commands (franky re-plans toward each target); stopping at the last target sent
    would let it travel on by the lag. The hold is the measured pose (DESIGN.md: "a hold must send the current
    pose")."""
    driver = Recorder(lag=20)  # 20 cycles behind: 2 cm at 1 mm a cycle
    loop = ControlLoop(driver, SafetyLayer(), rate_hz=100).start()
    try:
        loop.push([Command(np.array([0.0, 0.001 * k, 0.3]), DOWN, False) for k in range(1, 200)])
        time.sleep(0.3)
        with driver.lock:
            last_target = driver.sent[-1][1].copy()
        loop.estop()
        time.sleep(0.1)
    finally:
        loop.stop()
    held = [p for _, p in driver.sent[-5:]]
    assert all(np.allclose(p, held[0]) for p in held)
    assert 0.017 <= last_target[1] - held[0][1] <= 0.022  # where the arm was: the lag behind, within a cycle
    assert np.allclose(loop.last_sent()[:3, 3], held[0])


def test_the_estop_does_not_wait_for_the_next_scheduled_cycle() -> None:
    """At 20 Hz cycles are 50 ms apart; the hold goes out as soon as the cycle in flight is done."""
    latencies = []
    for pause in (0.013, 0.023, 0.037):  # somewhere inside a period
        loop = ControlLoop(Recorder(), SafetyLayer(), rate_hz=20).start()
        try:
            time.sleep(pause)
            loop.estop()
        finally:
            loop.stop()
        latencies.append(loop.stats.estop_ms)
    assert all(ms is not None and ms < 10 for ms in latencies), latencies  # waiting out the period took up to 50


def test_jitter_counts_a_slow_cycle() -> None:
    """A cycle whose driver call overran the period delays the next command; the jitter is measured between the
    commands sent, so it shows (a schedule that starts again after a late cycle would hide it from the lateness
    of cycle starts, which the loop measured before)."""

    class Slow(Recorder):
        ticks = 0

        def tick(self) -> None:
            self.ticks += 1
            if self.ticks == 10:
                time.sleep(0.03)

    loop = ControlLoop(Slow(), SafetyLayer(), rate_hz=100).start()
    time.sleep(0.3)
    loop.stop()
    jitter = loop.stats.jitter_ms(loop.period)
    assert len(jitter) == loop.stats.cycles - 1 and jitter.max() >= 15  # the 30 ms cycle: 20 ms off the period
    timing = loop.stats.timing()  # and the timing says where the rate went: the driver's call, not a late wake
    assert timing["restarts"] >= 1 and timing["lost_ms"] >= 15  # type: ignore[operator]
    assert max(loop.stats.driver_s) >= 0.03 and len(loop.stats.woke_late) == loop.stats.cycles


def test_the_watchdog_does_not_wait_for_the_next_scheduled_cycle() -> None:
    """At 4 Hz cycles are 250 ms apart; a stream that goes quiet is held at the watchdog's deadline (100 ms after
    the last command), not at the first cycle after it (up to a period later)."""
    driver = Recorder()
    loop = ControlLoop(driver, SafetyLayer(), rate_hz=4, watchdog_ms=100).start()
    try:
        p, q = driver.pose()
        loop.push([Command(p, q, False)])
        time.sleep(0.7)
    finally:
        loop.stop()
    assert loop.closed_reason is not None and loop.closed_reason.startswith("watchdog")
    assert loop.stats.watchdog_hold_ms is not None and loop.stats.watchdog_hold_ms < 50, loop.stats.watchdog_hold_ms


def _run_briefly(loop: ControlLoop) -> ControlLoop:
    loop.start()
    time.sleep(0.1)
    loop.stop()
    return loop


def test_the_loop_asks_for_the_real_time_scheduler_from_its_own_thread(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[tuple[str, int, int, int]] = []

    def fake(pid: int, policy: int, param: os.sched_param) -> None:
        calls.append((threading.current_thread().name, pid, policy, param.sched_priority))

    monkeypatch.setattr(os, "sched_setscheduler", fake)
    loop = _run_briefly(ControlLoop(Recorder(), SafetyLayer(), rate_hz=100, priority=10))
    assert calls == [("control-loop", 0, os.SCHED_FIFO, 10)] and loop.realtime == "SCHED_FIFO priority 10"
    assert loop.stats.cycles >= 5
    calls.clear()
    assert _run_briefly(ControlLoop(Recorder(), SafetyLayer(), priority=0)).realtime == "normal scheduling"
    assert calls == []  # priority 0: the scheduler is left alone


def test_a_refused_real_time_scheduler_leaves_the_loop_running_and_says_so(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(pid: int, policy: int, param: os.sched_param) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    loop = _run_briefly(ControlLoop(Recorder(), SafetyLayer(), rate_hz=100, priority=10))
    assert loop.stats.cycles >= 5 and loop.realtime is not None
    assert loop.realtime.startswith("normal scheduling") and "Operation not permitted" in loop.realtime


def test_the_loop_thread_runs_under_sched_fifo_where_the_process_may() -> None:
    allowed: list[bool] = []

    def probe() -> None:  # a throwaway thread: whether this process may use SCHED_FIFO at all
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            allowed.append(True)
        except PermissionError:
            allowed.append(False)

    t = threading.Thread(target=probe)
    t.start()
    t.join()
    if not allowed[0]:
        pytest.skip("this process may not use SCHED_FIFO (no CAP_SYS_NICE)")
    seen: list[int] = []
    driver = Recorder()
    driver.tick = lambda: seen.append(os.sched_getscheduler(0)) if not seen else None  # type: ignore[method-assign]
    loop = _run_briefly(ControlLoop(driver, SafetyLayer(), rate_hz=100, priority=10))
    assert seen == [os.SCHED_FIFO] and loop.realtime == "SCHED_FIFO priority 10"
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # the test's own thread is left as it was


def test_with_nothing_queued_the_hold_goes_on_to_the_last_pose_within_the_limits() -> None:
    # a 6 cm step at the end of a stream: the rate limits cut the first cycle short, and the hold used to stay
    # there, leaving the arm short of where the stream ended (a grasp closing off the handle)
    driver = Recorder()
    loop = ControlLoop(driver, SafetyLayer(), rate_hz=100, watchdog_ms=2000).start()
    try:
        loop.push([Command(np.array([0.0, 0.0, 0.3]), DOWN, False)])
        time.sleep(0.05)
        loop.push([Command(np.array([0.06, 0.0, 0.3]), DOWN, False)])
        time.sleep(0.015)
        assert np.allclose(loop.heading_for()[:3, 3], [0.06, 0.0, 0.3])  # where the hold is going, not where it is
        time.sleep(0.6)
        assert np.allclose(loop.heading_for(), loop.last_sent())  # there
    finally:
        loop.stop()
    first = next(p for _, p in driver.sent if p[0] > 0)
    assert first[0] < 0.05  # the limits held the first cycle back
    assert np.allclose(driver.sent[-1][1], [0.06, 0.0, 0.3], atol=1e-6)  # and the hold went on to the pose
    steps = np.diff([p[0] for _, p in driver.sent])
    # never a jump: the first cycle's step spans the 50 ms since the last check; braking at the acceleration limit
    # the rate limit may pass the pose by a few millimetres and come back (8 mm seen)
    assert np.abs(steps).max() < 0.03
    assert sum(n for k, n in loop.safety.counts.items() if k.startswith("rate_limited")) > 1


def test_a_driver_that_fails_ends_the_loop_with_a_hold_and_the_reason() -> None:
    """A bug fixed: an exception in the driver (the sim killed mid-pour) killed the loop's thread silently: no hold,
    no reason, the task left running. Now the loop holds where the driver still answers and closes the stream with
    the driver's error, which the command source's next push raises."""

    class Dying(Recorder):
        ticks = 0

        def tick(self) -> None:
            self.ticks += 1
            if self.ticks == 20:
                raise ConnectionError("the sim went away")

    driver = Dying()
    loop = ControlLoop(driver, SafetyLayer(), rate_hz=100).start()
    loop.push([Command(np.array([0.0, 0.001 * k, 0.3]), DOWN, False) for k in range(1, 60)])
    deadline = time.monotonic() + 1.0
    while loop.fault is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert loop.fault is not None and "ConnectionError: the sim went away" in loop.fault
    assert loop._thread is not None and not loop._thread.is_alive()
    held = driver.sent[-1][1]
    assert np.allclose(held, driver.sent[-2][1])  # the last thing sent was a hold where the arm was
    with pytest.raises(StreamClosed, match="driver failed"):
        loop.push([Command(np.array([0.0, 0.0, 0.3]), DOWN, False)])
    with pytest.raises(StreamClosed, match="driver failed"):
        loop.keep_alive()
    loop.stop()  # returns at once
    assert loop.stats.stopped is not None


def test_an_aborted_stream_stops_carrying_out_its_chunk_and_says_why() -> None:
    """The command source's policy went away: what is queued is dropped, the arm holds where it was sent last,
    and the source's next push or keep-alive fails with the reason."""
    driver = Recorder()
    loop = ControlLoop(driver, SafetyLayer(), rate_hz=100, watchdog_ms=2000).start()
    try:
        loop.push([Command(np.array([0.0, 0.001 * k, 0.3]), DOWN, False) for k in range(1, 101)])
        time.sleep(0.1)
        loop.abort("the policy service failed")
        sent = loop.stats.commands_from_stream
        time.sleep(0.2)
        assert loop.stats.commands_from_stream <= sent + 1 and loop.stats.commands_from_stream < 30
        with pytest.raises(StreamClosed, match="the policy service failed"):
            loop.keep_alive()
        with pytest.raises(StreamClosed, match="the policy service failed"):
            loop.push([Command(np.array([0.0, 0.0, 0.3]), DOWN, False)])
        assert np.allclose(driver.sent[-1][1], driver.sent[-5][1])  # holding, never silent
    finally:
        loop.stop()
