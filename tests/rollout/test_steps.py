"""The closed loop exists once (funcanon.rollout.steps): the same scripted scenario run through the in-process world
body and through the paced body on a control loop (the gateway's) makes the same decisions and sends the robot
the same gripper commands."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from funcanon.geometry import matrix
from funcanon.policy.chunking import ActionChunk
from funcanon.robot.control import ControlLoop
from funcanon.robot.safety import SafetyLayer
from funcanon.rollout.paced import PacedBody, Pacing, RobotState
from funcanon.rollout.steps import LoopSettings, StepFrames, run_plan
from funcanon.rollout.world import Trackers, WorldBody
from funcanon.schemas import AVOStep
from funcanon.sim.tasks import build_world, sample_scene
from funcanon.sim.world import World

PLAN = [AVOStep(step=1, action="grasp", actor="robot gripper", object="can"),
        AVOStep(step=2, action="place", actor="can", object="bowl")]


class Scripted:
    """A policy that keeps the hand where it is observed to be, its progress running on by 0.4 a chunk and the
    gripper closed in the part that ends the step: a grasp that closes on nothing. Every request is kept."""

    def __init__(self) -> None:
        self.asked: list[tuple[str, int, int]] = []

    def open(self, step: AVOStep) -> Any:
        policy = self

        class Session:
            frames = StepFrames(np.eye(4), False, None)

            def chunk(self, poses: np.ndarray, attempt: int, k: int) -> ActionChunk:
                policy.asked.append((step.action, attempt, k))
                progress = np.minimum(1.0, 0.4 * k + 0.05 * np.arange(16))
                return ActionChunk(np.tile(poses[-1], (16, 1)), (progress > 0.9).astype(float), progress)

            def end_attempt(self) -> None:
                pass

            def close(self, failed: bool) -> None:
                pass

        return Session()


class Recording:
    """A body's calls as the step machine makes them (a part by its length and whether it closes)."""

    def __init__(self, body: Any) -> None:
        self.body, self.calls = body, []

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self.body, name)

        def call(*args: Any) -> Any:
            if name == "carry_out":
                self.calls.append((name, len(args[0]), bool(args[0].closed[-1]), args[1] is None))
            elif name in ("grip", "finish_attempt"):
                self.calls.append((name, args[0]))
            elif name in ("before_chunk", "back_off", "rest", "grasped"):
                self.calls.append((name,))
            return attr(*args)
        return call


class WorldDriver:
    """A PyBullet world as a control loop's driver (the gateway's sim driver, in process): one tick, one control
    period of physics; the gripper's state and its changes are kept."""

    checks_success = True

    def __init__(self, world: World) -> None:
        self.world, self.grips = world, [world.gripper_closed]

    def clock(self) -> float:
        return self.world.steps * self.world.time_step

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.world.ee_pose()

    def command(self, position: np.ndarray, quat: np.ndarray) -> None:
        self.world.command_pose(position, quat)

    def hold(self) -> tuple[np.ndarray, np.ndarray]:
        p, q = self.pose()
        self.command(p, q)
        return p, q

    def gripper(self, closed: bool) -> None:
        if not self.grips or self.grips[-1] != closed:
            self.grips.append(closed)
        self.world.command_gripper(closed)

    def tick(self) -> None:
        self.world.step(2)

    def observe(self) -> RobotState:
        return RobotState(matrix(*self.world.ee_pose()), {n: matrix(*self.world.pose(n)) for n in ("can", "bowl")},
                          self.world.held())

    def observe_grasp(self, name: str) -> RobotState:
        return self.observe()


def _world() -> World:
    scene = sample_scene("put_in", "pose", "test", np.random.default_rng(0), {"object": "can", "receptacle": "bowl"})
    return build_world(scene, 0, np.random.default_rng(0))


def _closes(world: World) -> list[bool]:
    """The gripper's state and each change the world is commanded to make."""
    seen: list[bool] = [world.gripper_closed]
    command = world.command_gripper

    def kept(closed: bool) -> None:
        if not seen or seen[-1] != closed:
            seen.append(closed)
        command(closed)
    world.command_gripper = kept  # type: ignore[method-assign]
    return seen


@pytest.mark.parametrize("attempts", [1, 2])
def test_the_world_body_and_the_paced_body_run_the_same_loop(attempts: int) -> None:
    settings = LoopSettings(obs_horizon=2, n_action_steps=8, step_limit_s=20.0, grasp_attempts=attempts)
    runs = {}
    with _world() as world:
        grips = _closes(world)
        body, policy, events = Recording(WorldBody(world, Trackers(world, ["can", "bowl"], "ground_truth", 0.0, 0.0,
                                                                   0, {}))), Scripted(), []
        outcome = run_plan(PLAN, body, policy, settings, lambda kind, **d: events.append(kind))  # type: ignore[arg-type]
        runs["world"] = (body.calls, policy.asked, events, grips, outcome)
    with _world() as world:
        driver = WorldDriver(world)
        loop = ControlLoop(driver, SafetyLayer(), 100.0, 1000.0).start()
        try:
            body = Recording(PacedBody(driver, loop, Pacing(100.0, 0.2, 0.1, 0.5, 5.0, 0.3)))
            policy, events = Scripted(), []
            outcome = run_plan(PLAN, body, policy, settings, lambda kind, **d: events.append(kind))  # type: ignore[arg-type]
        finally:
            loop.stop()
        runs["paced"] = (body.calls, policy.asked, events, driver.grips, outcome)
    (w_calls, w_asked, w_events, w_grips, w_out), (p_calls, p_asked, p_events, p_grips, p_out) = runs.values()
    assert w_calls == p_calls and w_asked == p_asked and w_events == p_events
    assert w_asked == [("grasp", a, k) for a in range(1, attempts + 1) for k in range(3)]
    assert w_grips == p_grips == [False, True, False, True][:2 * attempts]  # closed; opened to back off, closed
    assert w_out.failure == p_out.failure == "step 1: the grasp of the can did not hold"
    assert w_out.regrasps == p_out.regrasps == attempts - 1 and events.count("regrasp") == attempts - 1
    assert [r.attempts for r in w_out.steps] == [r.attempts for r in p_out.steps] == [attempts]


def test_a_step_whose_actor_is_not_held_fails_before_any_chunk() -> None:
    with _world() as world:
        policy = Scripted()
        body = WorldBody(world, Trackers(world, ["can", "bowl"], "ground_truth", 0.0, 0.0, 0, {}))
        out = run_plan(PLAN[1:], body, policy, LoopSettings())  # type: ignore[arg-type]
    assert out.failure == "step 2: the can is not held" and policy.asked == [] and not out.steps[0].ok


def test_hand_orientation_is_kept_by_a_part_that_holds_still() -> None:
    """The paced body's commands for a chunk that holds the observed pose stay at the hand's pose."""
    with _world() as world:
        driver = WorldDriver(world)
        start = matrix(*world.ee_pose())
        loop = ControlLoop(driver, SafetyLayer(), 100.0, 1000.0).start()
        try:
            run_plan(PLAN[:1], PacedBody(driver, loop, Pacing(100.0, 0.2, 0.1, 0.5, 5.0, 0.3)), Scripted(),
                     LoopSettings())  # type: ignore[arg-type]
        finally:
            loop.stop()
        end = matrix(*world.ee_pose())
    assert np.linalg.norm(end[:3, 3] - start[:3, 3]) < 0.01
    assert Rotation.from_matrix(end[:3, :3] @ start[:3, :3].T).magnitude() < 0.05
