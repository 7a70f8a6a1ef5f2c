"""Drivers the gateway's tasks command. `sim`: a session of the sim service over gRPC, stepped in real time, one
control cycle per `tick`. The real arm's driver is funcanon.robot.franka.FrankaDriver; tasks cannot run on it yet
(POST /tasks answers 422), for want of a pose tracker for real objects."""

from __future__ import annotations

import contextlib

import grpc
import numpy as np

from services.common.grpc_setup import KEEPALIVE
from services.gen.funcanon.v1 import sim_pb2, sim_pb2_grpc

PHYSICS_HZ = 240.0
DRIVERS = ("sim",)


class SimDriver:
    """One sim session: `tick` steps the physics by one control period (2 or 3 steps of 1/240 s at 100 Hz)."""

    def __init__(self, target: str, task: str, level: str = "pose", seed: int = 0, rate_hz: float = 100.0,
                 categories: dict[str, str] | None = None, timeout_s: float = 30.0) -> None:
        self.channel = grpc.insecure_channel(target, options=KEEPALIVE)
        self.stub = sim_pb2_grpc.SimServiceStub(self.channel)
        self.timeout = timeout_s
        self.first = self.stub.Reset(sim_pb2.ResetRequest(task=task, level=level, seed=seed,
                                                          categories=categories or {}), timeout=60)
        self.session = self.first.session_id
        self.per_tick, self._owed = PHYSICS_HZ / rate_hz, 0.0
        self._target: sim_pb2.Pose | None = None

    def observe(self) -> sim_pb2.Observation:
        return self.stub.Observe(sim_pb2.SessionRequest(session_id=self.session), timeout=self.timeout)

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        ee = self.observe().ee
        return np.array(ee.position), np.array(ee.quaternion)

    def command(self, position: np.ndarray, quat: np.ndarray) -> None:
        """Kept for the next tick, which sends it with the physics steps in one call."""
        self._target = sim_pb2.Pose(position=[float(v) for v in position], quaternion=[float(v) for v in quat])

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
