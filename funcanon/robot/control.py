"""From action chunks to end-effector commands, and the paced loop that sends them to a driver.

The chunk math is the executor's: a chunk's poses are the actor's functional frame in the object's, so the TCP
target is O_world · pose · A_frame⁻¹ · grasp (the grasp transform measured when the grasp closed). The loop runs
at `rate_hz`, sends every command through the safety layer, holds the last pose when nothing new is queued,
and, when nothing fresh came for `watchdog_ms` or the e-stop is engaged, holds the pose the robot measures (not
the last one sent, which a real arm may not have reached) and closes the stream: it never goes silent."""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from funcanon.geometry import from_rot6d, matrix, observed_frame, relative_pose
from funcanon.robot.safety import SafetyLayer, Verdict

log = logging.getLogger(__name__)


class Driver(Protocol):
    """A robot the loop commands: the sim over its service, or a real arm."""

    def pose(self) -> tuple[np.ndarray, np.ndarray]: ...
    def command(self, position: np.ndarray, quat: np.ndarray) -> None: ...
    def gripper(self, closed: bool) -> None: ...
    def tick(self) -> None: ...  # one control cycle passes (a sim steps its physics; a real arm needs nothing)
    def hold(self) -> tuple[np.ndarray, np.ndarray]: ...  # stop at the measured pose now; returns it


class StepObserver:
    """A step's frames in the world and the recent history of the actor's frame in the object's, observed at the
    data's rate (once per carried-out pose, 10 Hz): the policy learnt from consecutive frames of that rate. `read`
    gives the object's body pose and the actor's (the TCP's when `a_frame` is None), in the world; with `free_yaw`
    the object's frame is read at world heading 0 (`observed_frame`, a symmetric frame as a policy of data
    format 6 or later learnt it)."""

    def __init__(self, read: Callable[[], tuple[np.ndarray, np.ndarray]], o_frame: np.ndarray,
                 a_frame: np.ndarray | None, horizon: int, free_yaw: bool = False) -> None:
        self.read, self.o_frame, self.a_frame, self.free_yaw = read, o_frame, a_frame, free_yaw
        self.history: deque[np.ndarray] = deque(maxlen=horizon)
        self.object_world = np.eye(4)
        self()

    def __call__(self) -> None:
        """Observe once: `object_world` is then the object's (observed) frame in the world."""
        obj, actor = self.read()
        self.object_world = observed_frame(obj @ self.o_frame, self.free_yaw)
        self.history.append(relative_pose(self.object_world, actor if self.a_frame is None else actor @ self.a_frame))

    def poses(self) -> np.ndarray:
        """(horizon, 9): the observed relative poses, oldest first, padded back with the oldest."""
        h = list(self.history)
        return np.stack([h[0]] * (self.history.maxlen - len(h)) + h)  # type: ignore[operator]


def chunk_targets(object_world: np.ndarray, poses: np.ndarray, actor_frame: np.ndarray | None = None,
                  grasp: np.ndarray | None = None) -> np.ndarray:
    """(T, 4, 4) TCP targets for a chunk's relative poses (T, 9). With an actor object (`actor_frame`, its
    functional frame in its body frame) the TCP follows through the grasp transform."""
    targets = object_world @ from_rot6d(poses)
    if actor_frame is not None:
        if grasp is None:
            raise ValueError("an actor object needs the grasp transform measured when the grasp closed")
        targets = targets @ np.linalg.inv(actor_frame) @ grasp
    return np.asarray(targets)


def close_on_arrival(closed: np.ndarray, gripper_closed: bool) -> np.ndarray:
    """A chunk part's gripper commands (T,) with a grasp's close put off to the part's last pose. The
    demonstrations close once the hand has arrived; the policy's gripper channel turns a few poses early, and
    fingers closed on the way catch the handle on the approach (docs/experiments.md: "close on arrival"). A part
    that ends open, or a gripper already closed, is left as it is."""
    closed = np.asarray(closed, dtype=bool)
    if gripper_closed or not closed.size or not closed[-1]:
        return closed
    return np.r_[np.zeros(len(closed) - 1, dtype=bool), True]


EMPTY_GRIP_M = 0.002  # fingers closer than this once closed hold nothing (what a robot's gripper width says)
LIFT_M = 0.08  # how far a grasp that closed on nothing lifts before it returns to where its step began


def back_off_path(hand: np.ndarray, begin: np.ndarray, lift_m: float = LIFT_M) -> np.ndarray:
    """(3, 4, 4) TCP waypoints out of a grasp that closed on nothing, back to the pose its step began at (a state
    the policy has seen, where a grasp starts): straight up by `lift_m`, across at that height (or the begin pose's,
    where higher) with the begin pose's orientation, and down to it."""
    up, over = hand.copy(), begin.copy()
    up[2, 3] += lift_m
    over[2, 3] = max(begin[2, 3], up[2, 3])
    return np.stack([up, over, begin])


@dataclass(frozen=True)
class Command:
    position: np.ndarray
    quat: np.ndarray
    closed: bool


def chunk_start(moved_s: float, poses: int, policy_hz: float, rate_hz: float) -> tuple[int, int]:
    """Where a chunk starts that comes `moved_s` of the robot's time after the observation it answers: the poses
    already due (pose k is due (k + 1) / policy_hz after it, as the policy learnt) are skipped, all but the last of
    `poses` at most, and the first one left is reached in the commands (at `rate_hz`) until it is due, one at least.
    Returns (poses skipped, commands to the first one left)."""
    skip = min(poses - 1, int(moved_s * policy_hz + 1e-9))
    return skip, max(1, round(((skip + 1) / policy_hz - moved_s) * rate_hz))


def interpolate(start: np.ndarray, targets: np.ndarray, closed: Iterable[bool], substeps: int,
                first: int | None = None) -> list[Command]:
    """Commands between consecutive targets (4x4, from `start`), `substeps` per target (`first` to the first one,
    where the first target is due sooner or later than a whole span away): linear in position, slerp in rotation;
    the gripper command of each target is held over the span that leads to it. One vectorised Slerp: this runs in
    the gateway beside the control loop's thread, and a slerp per command held the GIL."""
    frames = np.concatenate([start[None], targets])
    closed = [bool(c) for c in closed]
    first = substeps if first is None else first
    # in units of targets: k - 1 < t <= k for target k
    times = np.r_[np.arange(1, first + 1) / first, 1 + np.arange(1, (len(closed) - 1) * substeps + 1) / substeps]
    span = np.r_[np.zeros(first, dtype=int), 1 + np.arange((len(closed) - 1) * substeps) // substeps]
    positions = np.stack([np.interp(times, np.arange(len(frames)), frames[:, :3, 3][:, i]) for i in range(3)], 1)
    quats = Slerp(np.arange(len(frames)), Rotation.from_matrix(frames[:, :3, :3]))(times).as_quat()
    return [Command(p, q, closed[k]) for k, p, q in zip(span, positions, quats, strict=True)]


class StreamClosed(RuntimeError):
    """The loop closed its command stream (watchdog, e-stop, stop); the message says why."""


@dataclass
class LoopStats:
    cycles: int = 0
    commands_from_stream: int = 0
    holds: int = 0
    refused: int = 0
    sent_at: list[float] = field(default_factory=list)  # when each cycle's command went to the driver
    woke_late: list[float] = field(default_factory=list)  # per cycle: how long after its scheduled start it began
    driver_s: list[float] = field(default_factory=list)  # per cycle: time in the driver's calls (command, tick)
    behind: int = 0  # cycles that ended past the next one's scheduled start, after which the schedule restarted
    lost_s: float = 0.0  # the time those restarts dropped from the schedule: what the rate lost
    watchdog_hold_ms: float | None = None  # from the watchdog's deadline to the hold command sent
    estop_ms: float | None = None  # from the e-stop to the hold command sent
    started: float = 0.0
    stopped: float = 0.0

    @property
    def command_rate_hz(self) -> float:
        return self.cycles / max(self.stopped - self.started, 1e-9)

    def timing(self) -> dict[str, float | int | None]:
        """Where the cycles' time went (ms): the p99 of how late a cycle began (the thread waiting for a core or
        the GIL) and of its driver calls, and the schedule's restarts with the time they lost (the rate's loss)."""
        late, drv = np.asarray(self.woke_late) * 1000, np.asarray(self.driver_s) * 1000
        p99 = lambda a: round(float(np.percentile(a, 99)), 2) if len(a) else None  # noqa: E731
        return {"woke_late_p99_ms": p99(late), "driver_p99_ms": p99(drv), "restarts": self.behind,
                "lost_ms": round(self.lost_s * 1000, 1)}

    def jitter_ms(self, period_s: float) -> np.ndarray:
        """How far each interval between consecutive commands is from the period (ms): a late cycle counts,
        and so does the wait it causes before the next one."""
        return np.abs(np.diff(self.sent_at) - period_s) * 1000


def error_text(error: Exception) -> str:
    """One line for an error: an RPC error's status code and details (not its multi-line repr), else its type and
    message."""
    code, details = getattr(error, "code", None), getattr(error, "details", None)
    if callable(code) and callable(details):
        status = code()
        return f"{getattr(status, 'name', status)}: {str(details() or '')[:200]}"
    return f"{type(error).__name__}: {str(error).splitlines()[0][:200] if str(error) else ''}"


class ControlLoop:
    """A paced thread that owns the driver's command channel. `push` replaces what is queued; the loop sends one
    command per cycle, holding the last pose when the queue is empty."""

    def __init__(self, driver: Driver, safety: SafetyLayer, rate_hz: float = 100.0, watchdog_ms: float = 200.0,
                 priority: int = 0) -> None:
        self.driver, self.safety = driver, safety
        self.priority = priority  # SCHED_FIFO priority of the loop's thread (1-99), 0 for the normal scheduler
        self.realtime: str | None = None  # once started: how the thread is scheduled, in words
        self.period, self.watchdog_s = 1.0 / rate_hz, watchdog_ms / 1000
        self.queue: deque[Command] = deque()
        self.lock = threading.Lock()
        self.stats = LoopStats()
        self.closed_reason: str | None = None
        self.fault: str | None = None  # why the loop stopped by itself (its driver failed), if it did
        self._stop = threading.Event()
        self._wake = threading.Event()  # cuts the wait for the next cycle short (the e-stop, stop)
        self._estop_at: float | None = None
        self._thread: threading.Thread | None = None
        self._hold: Command | None = None
        self._goal: Command | None = None  # the last pose asked for, until the rate limits let the hold reach it
        self._gripper: bool | None = None
        self._fresh = time.monotonic()
        self._streaming = False  # the watchdog watches a stream between its first push and end_stream

    def start(self) -> ControlLoop:
        p, q = self.driver.pose()
        self.safety.reset(p, q)
        self._hold = Command(np.asarray(p, float), np.asarray(q, float), False)
        self._fresh = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="control-loop", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def last_command_closed(self) -> bool:
        """The gripper command last sent."""
        return bool(self._gripper)

    def last_sent(self) -> np.ndarray:
        """The pose last sent to the driver (4x4): where new commands start from."""
        assert self._hold is not None, "start the loop first"
        return matrix(self._hold.position, self._hold.quat)

    def heading_for(self) -> np.ndarray:
        """The pose the loop is taking the arm to (4x4): the last asked for, until the hold has reached it within
        the rate limits, then the pose last sent."""
        goal = self._goal or self._hold
        assert goal is not None, "start the loop first"
        return matrix(goal.position, goal.quat)

    def push(self, commands: list[Command]) -> None:
        """Queue `commands` in place of what is left; StreamClosed once the loop closed the stream."""
        with self.lock:
            if self.closed_reason is not None:
                raise StreamClosed(self.closed_reason)
            self.queue.clear()
            self.queue.extend(commands)
            self._fresh = time.monotonic()
            self._streaming = True

    def end_stream(self) -> None:
        """The command source is done for now: the loop holds the last pose with no watchdog until the next
        push (between the steps of a plan, while frames are computed)."""
        with self.lock:
            self._streaming = False

    def keep_alive(self) -> None:
        """A fresh word from the command source without new commands (the policy answered; nothing to change)."""
        with self.lock:
            if self.closed_reason is not None:
                raise StreamClosed(self.closed_reason)
            self._fresh = time.monotonic()

    def abort(self, reason: str) -> None:
        """The command source failed (its policy went away): nothing more queued is carried out, the loop holds the
        last pose, and the source's next push or keep-alive raises StreamClosed(reason)."""
        with self.lock:
            self._close(reason)

    def estop(self) -> None:
        """Engage the e-stop: the loop holds the pose at once (after the cycle in flight, without waiting for the
        next scheduled one), and every later command is refused until reset. Returns once the hold was sent."""
        self.safety.engage_estop()
        with self.lock:
            self._estop_at = time.monotonic()
            self.queue.clear()
            self.closed_reason = "e-stop engaged"
        self._wake.set()  # hold now, not at the next scheduled cycle
        deadline = time.monotonic() + 1.0
        while self.stats.estop_ms is None and self._thread is not None and self._thread.is_alive() \
                and time.monotonic() < deadline:
            time.sleep(self.period / 10)

    def _close(self, reason: str) -> None:
        self.queue.clear()
        if self.closed_reason is None:
            self.closed_reason = reason

    def _next(self, now: float) -> tuple[Command | None, str | None]:
        """The command for this cycle, or None and why it holds: "pose" (the last pose sent, nothing queued),
        "estop" or "watchdog" (stop where the robot is)."""
        with self.lock:
            if self._estop_at is not None:
                return None, "estop"
            if self.queue:
                self._fresh = now  # a queued command is as fresh as the stream that sent it
                return self.queue.popleft(), None
            if now >= self._deadline():
                self._close(f"watchdog: no fresh command for {self.watchdog_s * 1000:.0f} ms, holding the pose")
                return None, "watchdog"
            return None, "pose"

    def _deadline(self) -> float:
        """When the watchdog fires if nothing fresh comes (inf while it does not watch: no stream, or commands
        queued, which are fresh as they go out); the caller holds the lock."""
        if self._streaming and self.closed_reason is None and not self.queue:
            return self._fresh + self.watchdog_s
        return float("inf")

    def _approach(self) -> None:
        """With nothing queued, go on toward the last pose asked for within the rate limits: a stream's last poses,
        slowed by the limits, would otherwise leave the arm short of them (a grasp closing before the handle)."""
        assert self._goal is not None
        verdict = self._toward(self._goal)
        if not verdict.ok or not verdict.limited:
            self._goal = None  # refused, or there

    def _toward(self, cmd: Command) -> Verdict:
        """Pass `cmd` through the safety layer; where it is allowed, what the layer lets through is what the loop
        sends (and holds) from now on."""
        verdict = self.safety.check(cmd.position, cmd.quat)
        if verdict.ok:
            self._hold = Command(verdict.position, verdict.quat, cmd.closed)  # type: ignore[arg-type]
        return verdict

    def _stop_here(self, why: str) -> None:
        """Hold the pose the robot measures from now on (a real arm lags the commands sent), and put the latency
        from the e-stop or the watchdog's deadline to the hold in the stats."""
        p, q = self.driver.hold()
        self._hold, self._goal = Command(np.asarray(p, float), np.asarray(q, float), bool(self._gripper)), None
        now = time.monotonic()
        with self.lock:
            if why == "estop" and self._estop_at is not None:
                self.stats.estop_ms, self._estop_at = (now - self._estop_at) * 1000, None
            elif why == "watchdog":
                self.stats.watchdog_hold_ms = (now - self._fresh - self.watchdog_s) * 1000

    def _schedule(self) -> None:
        """Put the loop's thread under the real-time scheduler where asked, as a robot's control thread is run:
        other processes then delay a cycle less (both cores busy here: 96-98 -> 99 Hz, jitter p99 4.8-5.5 -> 2.6-2.7
        ms, bench/control_loop.py). Without the privilege (CAP_SYS_NICE) it runs on, normally scheduled."""
        if self.priority <= 0:
            self.realtime = "normal scheduling"
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))  # 0: the calling thread
            self.realtime = f"SCHED_FIFO priority {self.priority}"
        except OSError as e:  # EPERM without the privilege, EINVAL for a priority out of 1-99
            self.realtime = f"normal scheduling (SCHED_FIFO priority {self.priority} refused: {e.strerror or e})"

    def _run(self) -> None:
        try:
            self._cycles()
        except Exception as e:  # a driver that fails (a dead sim, a lost connection to the arm) ends the loop with why
            self._fault(e)
        finally:
            self.stats.stopped = time.monotonic()

    def _fault(self, error: Exception) -> None:
        """Hold where the driver still answers, and close the stream with the driver's error as the reason, so that
        the command source's next push or keep-alive fails with it (a task ends `failed`, not `running`)."""
        reason = f"{getattr(self.driver, 'name', 'the robot')}'s driver failed: {error_text(error)}"
        log.error("control loop stopped: %s", reason)
        try:
            self.driver.hold()
        except Exception as e:  # the driver is gone: nothing more can be commanded
            reason += f" (and no hold could be sent: {type(e).__name__})"
        with self.lock:
            self._close(reason)
            self.fault = reason

    def _cycles(self) -> None:
        self._schedule()
        self.stats.started = next_t = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            self.stats.woke_late.append(max(0.0, now - next_t))
            cmd, held = self._next(now)
            if cmd is not None:
                if self._toward(cmd).ok:
                    self._goal = cmd
                    self.stats.commands_from_stream += 1
                else:
                    self.stats.refused += 1
                    held = "pose"
            elif held == "pose" and self._goal is not None:
                self._approach()
            if held is not None:
                self.stats.holds += 1
            sent = self._hold
            assert sent is not None
            t_driver = time.monotonic()
            if held in ("estop", "watchdog"):
                self._stop_here(held)
            else:
                if held is None and sent.closed != self._gripper:
                    self.driver.gripper(sent.closed)
                    self._gripper = sent.closed
                self.driver.command(sent.position, sent.quat)
            self.stats.sent_at.append(time.monotonic())
            self.driver.tick()
            self.stats.driver_s.append(time.monotonic() - t_driver)
            self.stats.cycles += 1
            next_t += self.period
            now = time.monotonic()
            with self.lock:
                deadline = self._deadline()
            delay = min(next_t, deadline) - now
            if delay > 0:
                self._wake.wait(delay)
                self._wake.clear()
                if deadline < next_t and time.monotonic() >= deadline:  # woken for the watchdog: hold now, and
                    next_t = deadline  # the schedule goes on from here
            else:  # behind: start the schedule again rather than burst, which adds jitter and gains no rate;
                # a late cycle, not the watchdog's deadline, is what the rate loses
                if now >= next_t:
                    self.stats.behind += 1
                    self.stats.lost_s += now - next_t
                next_t = time.monotonic()
        if self._estop_at is not None:  # stopped before the cycle that holds: hold now, never skip it
            self._stop_here("estop")
            self.driver.tick()
