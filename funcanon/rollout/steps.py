"""The closed loop, once: a plan's AVO steps run one after another, each by chunks from the policy until its
progress channel says it is done (`ChunkFollower`), within a time limit on the robot's clock; a grasp closes on
arrival and, where it did not hold, backs off to where its step began and runs again; a place lets go. What
carries the commands out (a PyBullet world stepped in process, a control loop paced at 100 Hz) is a `Body`, and
where frames and chunks come from (a model in process, the services) a `StepPolicy`."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np

from funcanon.geometry import free_yaw
from funcanon.policy.chunking import ActionChunk, ChunkFollower
from funcanon.robot.control import StepObserver, StreamClosed
from funcanon.schemas import GRIPPER, RELEASE_AFTER, AVOStep


class RolloutFailed(RuntimeError):
    """A step could not go on; the message is the failure's reason."""


class GraspMissed(RolloutFailed):
    """A grasp that did not hold: the step may back off and run again (`LoopSettings.grasp_attempts`)."""


@dataclass(frozen=True)
class LoopSettings:
    """What the loop needs of the served checkpoint (obs_horizon, n_action_steps, symmetric_yaw: its
    PolicyConfig's) and of the operator (the step's time limit, how often a grasp may run)."""

    obs_horizon: int = 2
    n_action_steps: int = 8
    symmetric_yaw: str = "world"
    step_limit_s: float = 15.0
    grasp_attempts: int = 1


@dataclass(frozen=True)
class StepFrames:
    """A step's functional frames in their bodies' frames: the object's (and whether its yaw is free) and the
    actor's (None: the robot's gripper, whose frame is the TCP)."""

    object_frame: np.ndarray
    object_symmetric: bool
    actor_frame: np.ndarray | None


class StepSession(Protocol):
    """The policy for one step: its frames, and a chunk for each observation."""

    frames: StepFrames

    def chunk(self, poses: np.ndarray, attempt: int, k: int) -> ActionChunk:
        """Chunk `k` of attempt `attempt` for the observed relative poses (obs_horizon, 9)."""
        ...

    def end_attempt(self) -> None:
        """An attempt's chunks are all in (a service's stream for it ends)."""
        ...

    def close(self, failed: bool) -> None:
        """The step is over (`failed`: by an error)."""
        ...


class StepPolicy(Protocol):
    def open(self, step: AVOStep) -> StepSession: ...


class Body(Protocol):
    """A robot with its scene and clock, as the step machine commands it."""

    def clock(self) -> float:
        """Seconds of the robot's time (a step's limit counts these)."""
        ...

    def hand(self) -> np.ndarray:
        """The TCP's pose (4 x 4) as the robot measures it."""
        ...

    def observer(self, obj: str, actor: str | None, frames: StepFrames, horizon: int,
                 free_yaw: bool) -> StepObserver:
        """A step's observations of the actor's frame in the object's (`actor` None: the gripper)."""
        ...

    def before_chunk(self) -> None:
        """Just before a chunk is asked for (a paced body notes what it still has queued; a stop is raised)."""
        ...

    def carry_out(self, part: ActionChunk, ahead: ActionChunk | None, observer: StepObserver, frames: StepFrames,
                  grasp: np.ndarray | None) -> None:
        """Carry out a chunk's `part`, observing as the policy learnt. `ahead`: the poses after it in the plan being
        followed, for a robot that may run on while the next chunk is late; None where the part ends the step."""
        ...

    def finish_attempt(self, verb: str) -> dict[str, Any]:
        """Once an attempt's last part is sent: until it is carried out (and the hand settled, where the gripper
        acts next); returns what the body measured of the attempt."""
        ...

    def grip(self, closed: bool) -> None: ...

    def grasped(self, obj: str) -> np.ndarray | None:
        """The grasp transform (the TCP in `obj`'s body frame) if the gripper holds `obj`, else None."""
        ...

    def back_off(self, begin: np.ndarray) -> None:
        """Open and go back to `begin` (the TCP pose a missed grasp's step began at)."""
        ...

    def rest(self) -> None:
        """After the plan: keep still while the liquid or the object settles."""
        ...


Emit = Callable[..., None]


def _ignore(kind: str, **data: Any) -> None:
    pass


@dataclass
class StepRecord:
    """How one step went: its chunks, leaps (chunks set aside by the follower), attempts, the robot's seconds, and
    where it ended (the actor's frame in the object's, m, as last observed)."""

    step: int
    action: str
    actor: str
    object: str
    chunks: int = 0
    leaps: int = 0
    attempts: int = 0
    seconds: float = 0.0
    ended_at: list[float] = field(default_factory=list)
    ok: bool = False

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class PlanOutcome:
    steps: list[StepRecord]
    failure: str | None

    @property
    def regrasps(self) -> int:
        """Grasps run again after one that did not hold."""
        return sum(r.attempts - 1 for r in self.steps)


def run_plan(plan: Iterable[AVOStep], body: Body, policy: StepPolicy, settings: LoopSettings,
             emit: Emit = _ignore) -> PlanOutcome:
    """Every step in turn until one fails; then the body rests (the liquid settles). A failure's reason is kept,
    with the steps run so far; errors of the transport (a service call) are not caught here."""
    records: list[StepRecord] = []
    outcome = PlanOutcome(records, None)
    grasp: np.ndarray | None = None
    try:
        for step in plan:
            emit("step", **step.model_dump())
            record = StepRecord(step.step, step.action, step.actor, step.object)
            records.append(record)
            grasp = run_step(step, body, policy, settings, grasp, record, emit)
            record.ok = True
        body.rest()
    except (RolloutFailed, StreamClosed) as e:
        outcome.failure = str(e)
    return outcome


def run_step(step: AVOStep, body: Body, policy: StepPolicy, settings: LoopSettings, grasp: np.ndarray | None,
             record: StepRecord, emit: Emit = _ignore) -> np.ndarray | None:
    """One step closed loop; returns the grasp transform (measured when a grasp closes, else the one held)."""
    actor = None if step.actor == GRIPPER else step.actor
    session = policy.open(step)
    failed = True
    try:
        if actor is not None and grasp is None:
            raise RolloutFailed(f"step {step.step}: the {actor} is not held")
        frames = session.frames
        yaw_free = free_yaw(settings.symmetric_yaw, frames.object_symmetric)
        begin, started = body.hand(), body.clock()
        observer = body.observer(step.object, actor, frames, settings.obs_horizon, yaw_free)
        while True:
            record.attempts += 1
            try:
                _attempt(step, body, session, settings, observer, frames, grasp, started, record, emit)
            finally:
                record.seconds = round(body.clock() - started, 2)
                record.ended_at = np.round(observer.poses()[-1, :3], 4).tolist()
            if step.action == "grasp":
                body.grip(True)  # a grasp ends closed, as a place ends open
                grasp = body.grasped(step.object)
                if grasp is None:
                    reason = f"step {step.step}: the grasp of the {step.object} did not hold"
                    if record.attempts >= settings.grasp_attempts:
                        raise GraspMissed(reason)
                    emit("regrasp", step=step.step, attempt=record.attempts, reason=reason)
                    body.back_off(begin)
                    observer = body.observer(step.object, actor, frames, settings.obs_horizon, yaw_free)
                    continue
            elif step.action in RELEASE_AFTER:
                body.grip(False)
            failed = False
            return grasp
    finally:
        session.close(failed)


def _attempt(step: AVOStep, body: Body, session: StepSession, settings: LoopSettings, observer: StepObserver,
             frames: StepFrames, grasp: np.ndarray | None, started: float, record: StepRecord, emit: Emit) -> None:
    """Chunks until the step's progress passes the follower's mark; RolloutFailed past the step's time limit."""
    follower, k = ChunkFollower(settings.n_action_steps), 0
    t0, robot_t0 = time.monotonic(), body.clock()
    while not follower.done:
        if body.clock() - started >= settings.step_limit_s:
            raise RolloutFailed(f"step {step.step} ({step.action}) ran past its {settings.step_limit_s:g} s limit")
        body.before_chunk()
        part = follower.next(session.chunk(observer.poses(), record.attempts, k))
        ahead = None if follower.done else follower.ahead()
        body.carry_out(part, ahead, observer, frames, grasp)
        k += 1
    session.end_attempt()
    record.chunks += k
    record.leaps += follower.leaps
    measured = body.finish_attempt(step.action)
    emit("step_done", step=step.step, attempt=record.attempts, chunks=k, leaps=follower.leaps,
         seconds=round(time.monotonic() - t0, 2), robot_seconds=round(body.clock() - robot_t0, 2), **measured)
