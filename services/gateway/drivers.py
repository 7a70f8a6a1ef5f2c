"""Drivers the gateway's tasks command, each with the scene it sees. `sim`: a session of the sim service over gRPC,
stepped in real time, one control cycle per `tick`; the sim knows where its objects are and checks the task.
`franka`: a real Panda through funcanon.robot.franka.FrankaDriver, the objects' poses registered in the request and,
with a depth camera, tracked from there (funcanon.robot.scene), and no check of the outcome."""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass

import grpc
import numpy as np

from funcanon.geometry import matrix
from funcanon.robot.franka import FrankaDriver
from funcanon.robot.scene import RegisteredScene
from funcanon.rollout.paced import RobotState
from services.common.auth import keyed_channel
from services.common.grpc_setup import KEEPALIVE
from services.gen.funcanon.v1 import sim_pb2, sim_pb2_grpc

PHYSICS_HZ = 240.0


@dataclass(frozen=True)
class SceneItem:
    """An object of the task's scene, as the aligner and the policy service know it."""

    name: str
    category: str
    mesh_key: str


def _pose(p: sim_pb2.Pose) -> np.ndarray:
    return matrix(np.array(p.position), np.array(p.quat_xyzw))


class SimDriver:
    """One sim session: `tick` steps the physics by one control period (2 or 3 steps of 1/240 s at 100 Hz), so the
    sim's time runs behind the wall clock on a machine too slow for the rate, and `clock` is the sim's."""

    checks_success = True

    def __init__(self, target: str, task: str, level: str = "pose", seed: int = 0, rate_hz: float = 100.0,
                 categories: dict[str, str] | None = None, timeout_s: float = 30.0, key: str | None = None) -> None:
        self.name = f"the sim service at {target}"  # how a failure names it
        self.channel = keyed_channel(target, key, KEEPALIVE)
        self.stub = sim_pb2_grpc.SimServiceStub(self.channel)
        self.timeout = timeout_s
        first = self.stub.Reset(sim_pb2.ResetRequest(task=task, level=level, seed=seed, categories=categories or {}),
                                timeout=60)
        self.session = first.session_id
        self.scene = [SceneItem(o.name, o.category, o.mesh_key) for o in first.objects]
        self.per_tick, self._owed, self.stepped = PHYSICS_HZ / rate_hz, 0.0, 0
        self._target: sim_pb2.Pose | None = None

    def clock(self) -> float:
        """Seconds of the robot's time: the physics this driver has stepped (a step's time limit counts these)."""
        return self.stepped / PHYSICS_HZ

    def observe(self) -> RobotState:
        o = self.stub.Observe(sim_pb2.SessionRequest(session_id=self.session), timeout=self.timeout)
        return RobotState(_pose(o.ee), {s.name: _pose(s.pose) for s in o.objects}, o.held or None)

    def observe_grasp(self, name: str) -> RobotState:
        """What the sim sees once the gripper closed for a grasp of `name` (the physics says what it holds)."""
        return self.observe()

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        ee = self.stub.Observe(sim_pb2.SessionRequest(session_id=self.session), timeout=self.timeout).ee
        return np.array(ee.position), np.array(ee.quat_xyzw)

    def command(self, position: np.ndarray, quat: np.ndarray) -> None:
        """Kept for the next tick, which sends it with the physics steps in one call."""
        self._target = sim_pb2.Pose(position=[float(v) for v in position], quat_xyzw=[float(v) for v in quat])

    def hold(self) -> tuple[np.ndarray, np.ndarray]:
        """Stop at the pose the sim measures: the target of the next tick."""
        p, q = self.pose()
        self.command(p, q)
        return p, q

    def gripper(self, closed: bool) -> None:
        self.stub.CommandGripper(sim_pb2.CommandGripperRequest(session_id=self.session, closed=closed),
                                 timeout=self.timeout)

    def tick(self) -> None:
        self._owed += self.per_tick
        steps = int(self._owed)
        target, self._target = self._target, None
        if steps:
            self._owed -= steps
            self.stub.Step(sim_pb2.StepRequest(session_id=self.session, steps=steps, target=target),
                           timeout=self.timeout)
            self.stepped += steps
        elif target is not None:
            self.stub.CommandPose(sim_pb2.CommandPoseRequest(session_id=self.session, target=target),
                                  timeout=self.timeout)

    def success(self) -> tuple[list[bool], str]:
        """[sub-task 1, task success], and why the task's check fails (empty when it succeeds)."""
        r = self.stub.Success(sim_pb2.SessionRequest(session_id=self.session), timeout=self.timeout)
        return list(r.subtask_success), r.shortfall

    def close(self) -> None:
        with contextlib.suppress(grpc.RpcError):
            self.stub.Close(sim_pb2.SessionRequest(session_id=self.session), timeout=5)
        self.channel.close()


class FrankaTaskDriver:
    """A real arm and its scene, registered (an object the gripper closes on, the fingers stopping apart, moves with
    the hand until it opens) or tracked by a camera. No sensor checks the task, so `success` says nothing."""

    checks_success = False

    def __init__(self, arm: FrankaDriver, scene: list[SceneItem], objects: RegisteredScene) -> None:
        self.arm, self.scene, self.objects = arm, scene, objects

    def _ee(self) -> np.ndarray:
        return matrix(*self.arm.pose())

    def clock(self) -> float:
        """Seconds of the robot's time: a real arm's is the wall clock."""
        return time.monotonic()

    def observe(self) -> RobotState:
        ee = self._ee()
        return RobotState(ee, self.objects.observe(ee), self.objects.held)

    def observe_grasp(self, name: str) -> RobotState:
        """Once the gripper closed for a grasp of `name`: held if the fingers stopped on something."""
        if self.objects.held is None and self.arm.holding():
            self.objects.grasp(name, self._ee())
        return self.observe()

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.arm.pose()

    def command(self, position: np.ndarray, quat: np.ndarray) -> None:
        self.arm.command(position, quat)

    def hold(self) -> tuple[np.ndarray, np.ndarray]:
        return self.arm.hold()

    def gripper(self, closed: bool) -> None:
        if not closed:
            self.objects.release(self._ee())
        self.arm.gripper(closed)

    def tick(self) -> None:
        self.arm.tick()

    def success(self) -> tuple[list[bool], str]:
        return [], "no sensor checks the outcome on the franka driver"

    def close(self) -> None:
        try:
            self.arm.close()
        finally:
            self.objects.close()
