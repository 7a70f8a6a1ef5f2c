"""The step machine's body on a robot commanded at a fixed rate: each chunk's part is interpolated into commands
for a `ControlLoop` (which runs them under the safety layer and holds when they stop coming), carried out on the
robot's time while the next chunk is computed, with the rest of the chunk queued behind the part so that a late
chunk finds the hand still moving. The gateway runs its tasks on it, over a sim session or a real arm."""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from funcanon.geometry import matrix
from funcanon.perception.filtering import PoseFilter
from funcanon.policy.chunking import ActionChunk
from funcanon.robot.control import (
    ControlLoop,
    StepObserver,
    StreamClosed,
    back_off_path,
    chunk_start,
    chunk_targets,
    close_on_arrival,
    interpolate,
)
from funcanon.rollout.steps import StepFrames
from funcanon.schemas import RELEASE_AFTER

POLICY_HZ = 10.0  # the rate of a chunk's poses
SETTLE_STILL = 6  # observations 20 ms apart within 1 mm of each other: the hand has stopped (PacedBody._settle)


@dataclass(frozen=True)
class RobotState:
    """The hand and the objects (4 x 4 poses in the driver's frame) and what is held (None: nothing)."""

    ee: np.ndarray
    objects: dict[str, np.ndarray]
    held: str | None


class RobotDriver(Protocol):
    """What the paced body reads of a robot besides what its control loop commands."""

    def clock(self) -> float: ...
    def observe(self) -> RobotState: ...
    def observe_grasp(self, name: str) -> RobotState: ...  # once the gripper closed for a grasp of `name`
    def pose(self) -> tuple[np.ndarray, np.ndarray]: ...  # the hand alone (no camera's tracking)


@dataclass(frozen=True)
class Pacing:
    """How the commands are timed. `lead_s`: how much of a part is left when the next observation is taken;
    `chunk_ahead_s`: how far ahead of the observation's time a chunk is carried out; `settle_s`, `settle_mm`: how
    long and how close the hand may settle before the gripper acts; `back_off_speed`: m/s of a missed grasp's way
    back."""

    rate_hz: float
    lead_s: float
    chunk_ahead_s: float
    settle_s: float
    settle_mm: float
    back_off_speed: float


class PacedBody:
    """`check` raises where the task must stop (cancel, e-stop); it is called wherever the body waits."""

    def __init__(self, driver: RobotDriver, loop: ControlLoop, pacing: Pacing,
                 check: Callable[[], None] = lambda: None) -> None:
        self.driver, self.loop, self.p, self.check = driver, loop, pacing, check
        self.filters: dict[str, PoseFilter] = {}
        self._asked, self._queued = 0.0, 0
        self._hand_from = np.zeros(3)
        self._object_world = np.eye(4)
        self.latencies: list[float] = []

    def clock(self) -> float:
        return self.driver.clock()

    def hand(self) -> np.ndarray:
        return matrix(*self.driver.pose())

    def observer(self, obj: str, actor: str | None, frames: StepFrames, horizon: int,
                 free_yaw: bool) -> StepObserver:
        """Observations from the driver's poses, each object's smoothed by a `PoseFilter` of its own for the step
        (in the hand's frame while held)."""
        filters = {name: PoseFilter() for name in (obj, actor) if name is not None}

        def bodies() -> tuple[np.ndarray, np.ndarray]:
            state = self.driver.observe()

            def read(name: str) -> np.ndarray:
                return filters[name](state.objects[name], state.ee if state.held == name else None)
            return read(obj), state.ee if actor is None else read(actor)

        observer = StepObserver(bodies, frames.object_frame, frames.actor_frame, horizon, free_yaw)
        self._hand_from = self.hand()[:3, 3]  # the hand alone: a camera's tracking of the objects takes 0.1 s
        self._object_world, self.latencies = observer.object_world, []
        return observer

    def before_chunk(self) -> None:
        self.check()
        self._asked, self._queued = time.monotonic(), len(self.loop.queue)  # the commands left of the plan now

    def carry_out(self, part: ActionChunk, ahead: ActionChunk | None, observer: StepObserver, frames: StepFrames,
                  grasp: np.ndarray | None) -> None:
        last = ahead is None
        ahead = part[:0] if ahead is None else ahead
        latency_ms = (time.monotonic() - self._asked) * 1000
        self.latencies.append(latency_ms)
        try:
            self.loop.keep_alive()
        except StreamClosed as e:
            raise StreamClosed(f"{e} (the policy's chunk took {latency_ms:.0f} ms)") from None
        # behind the part, the rest of the plan it follows: carried out only while the next chunk is late
        targets = chunk_targets(self._object_world, part.then(ahead).poses, frames.actor_frame, grasp)
        # the robot's time since the observation: the commands carried out meanwhile (none where it held still, as
        # before a step's first chunk), and the chunk carried out chunk_ahead_s ahead of that
        rate = self.p.rate_hz
        moved = max(0, self._queued - len(self.loop.queue)) / rate + self.p.chunk_ahead_s
        skip, first = chunk_start(moved, len(part), POLICY_HZ, rate)
        # a new part replaces the rest of the last, so a grasp's close comes where its step ends; the poses ahead
        # keep the gripper as the part leaves it
        closed = close_on_arrival(part.closed, self.loop.last_command_closed())
        closed = np.r_[closed, np.repeat(closed[-1], len(ahead))]
        substeps = int(rate / POLICY_HZ)
        self.loop.push(interpolate(self.loop.last_sent(), targets[skip:], closed[skip:], substeps, first))
        if not last:  # the step goes on: observed twice, one pose apart, as the policy learnt (10 Hz)
            spare = len(ahead) * substeps / rate
            self._wait_idle(spare + self.p.lead_s + 1.0 / POLICY_HZ)
            observer()
            self._wait_idle(spare + self.p.lead_s)
            observer()
            self._object_world = observer.object_world

    def finish_attempt(self, verb: str) -> dict[str, Any]:
        self._wait_idle(0.0)
        self.loop.end_stream()
        settled = self._settle() if verb == "grasp" or verb in RELEASE_AFTER else None
        lat = self.latencies or [0.0]
        return {"chunk_ms_p50": round(float(np.median(lat)), 1), "chunk_ms_max": round(max(lat), 1),
                "hand_from": np.round(self._hand_from, 3).tolist(),
                "hand_to": np.round(self.driver.observe().ee[:3, 3], 3).tolist(),  # m, in the driver's frame
                "target_to": np.round(self.loop.heading_for()[:3, 3], 3).tolist(), "settle_s": settled}

    def grip(self, closed: bool) -> None:
        self.hold(closed, 0.4 if closed else 0.3)

    def grasped(self, obj: str) -> np.ndarray | None:
        state = self.driver.observe_grasp(obj)
        return None if state.held != obj else np.asarray(np.linalg.inv(state.objects[obj]) @ state.ee)

    def back_off(self, begin: np.ndarray) -> None:
        """Open, and take the hand along `back_off_path` to `begin` at `back_off_speed`, through the safety layer."""
        self.hold(False, 0.3)
        last, commands = self.loop.last_sent(), []
        for waypoint in back_off_path(last, begin):
            span = float(np.linalg.norm(waypoint[:3, 3] - last[:3, 3])) / self.p.back_off_speed
            commands += interpolate(last, waypoint[None], [False], max(1, int(np.ceil(span * self.p.rate_hz))))
            last = waypoint
        self.loop.push(commands)
        self._wait_idle()
        self.loop.end_stream()

    def rest(self) -> None:
        self.hold(self.loop.last_command_closed(), 1.0)

    def hold(self, closed: bool, seconds: float) -> None:
        """Keep the hand where it was sent, the gripper `closed`, for `seconds`."""
        last, n = self.loop.last_sent(), max(1, int(seconds * POLICY_HZ))
        self.loop.push(interpolate(last, np.repeat(last[None], n, axis=0), [closed] * n,
                                   int(self.p.rate_hz / POLICY_HZ)))
        self._wait_idle()
        self.loop.end_stream()

    def _wait_idle(self, until_left_s: float = 0.0) -> None:
        """Until the loop has at most `until_left_s` of commands queued."""
        while len(self.loop.queue) > until_left_s * self.p.rate_hz:
            self.check()
            if self.loop.closed_reason is not None:
                raise StreamClosed(self.loop.closed_reason)
            time.sleep(0.002)

    def _settle(self) -> float:
        """Wait (at most `settle_s`) for the hand to come within `settle_mm` of where the loop takes it, or to stop
        short of it (a finger against the handle), the loop holding it: the gripper changes where the step ends,
        not where a trailing arm is. Returns the seconds waited."""
        t0 = time.monotonic()
        target = self.loop.heading_for()[:3, 3]
        seen: deque[np.ndarray] = deque(maxlen=SETTLE_STILL)
        while time.monotonic() - t0 < self.p.settle_s:
            self.check()
            seen.append(self.driver.pose()[0])  # the hand alone: a camera's tracking of the objects takes 0.1 s
            if np.linalg.norm(seen[-1] - target) <= self.p.settle_mm / 1000:
                break
            if len(seen) == SETTLE_STILL and np.linalg.norm(seen[-1] - seen[0]) < 0.001:
                break  # still for 0.1 s: blocked where it is
            time.sleep(0.02)
        return round(time.monotonic() - t0, 2)
