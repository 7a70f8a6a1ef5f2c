"""gRPC front-end of the sim: SimService over a SessionPool, with health checking, reflection and keepalive.
Bad requests get INVALID_ARGUMENT, unknown sessions NOT_FOUND, a full pool RESOURCE_EXHAUSTED."""

from __future__ import annotations

from collections.abc import Callable
from concurrent import futures
from typing import TypeVar

import grpc
import numpy as np

from funcanon.sim.session import Session, SessionPool
from services.common.auth import KeyInterceptor, Keys
from services.common.grpc_setup import KEEPALIVE, SERVING, add_health_and_reflection
from services.gen.funcanon.v1 import sim_pb2, sim_pb2_grpc
from services.sim.errors import EXPECTED, status_of
from services.sim.settings import SimSettings

T = TypeVar("T")


def observation(session: Session) -> sim_pb2.Observation:
    o = session.observe()
    return sim_pb2.Observation(
        session_id=o.session_id, step=o.step, sim_time=o.sim_time,
        ee=sim_pb2.Pose(position=o.ee_position, quat_xyzw=o.ee_quat_xyzw), gripper_opening=o.gripper_opening,
        held=o.held, objects=[sim_pb2.ObjectState(name=x.name, category=x.category, role=x.role,
                                                  pose=sim_pb2.Pose(position=x.position, quat_xyzw=x.quat_xyzw),
                                                  mesh_sha256=x.mesh_sha256, mesh_key=x.mesh_key)
                                 for x in o.objects])


def command_target(session: Session, target: sim_pb2.Pose) -> float:
    """Command the TCP to a pose; ValueError (INVALID_ARGUMENT) unless it has 3 + 4 values."""
    p, q = list(target.position), list(target.quat_xyzw)
    if len(p) != 3 or len(q) != 4:
        raise ValueError(f"a pose needs 3 position and 4 quaternion values, got {len(p)} and {len(q)}")
    return session.command_pose(np.array(p), np.array(q))


class SimServicer(sim_pb2_grpc.SimServiceServicer):
    def __init__(self, pool: SessionPool) -> None:
        self.pool = pool

    def _run(self, context: grpc.ServicerContext, fn: Callable[[], T]) -> T:
        try:
            return fn()
        except EXPECTED as e:
            _, code, message = status_of(e)
            context.abort(code, message)
            raise  # abort raises; this line is for the type checker

    def _with(self, context: grpc.ServicerContext, session_id: str, fn: Callable[[Session], T]) -> T:
        def call() -> T:
            session = self.pool.get(session_id)
            with session.lock:
                return fn(session)
        return self._run(context, call)

    def Reset(self, request: sim_pb2.ResetRequest, context: grpc.ServicerContext) -> sim_pb2.Observation:
        session = self._run(context, lambda: self.pool.create(request.task, request.level or "pose", request.seed,
                                                              request.split or "test", dict(request.categories)))
        return observation(session)

    def Observe(self, request: sim_pb2.SessionRequest, context: grpc.ServicerContext) -> sim_pb2.Observation:
        return self._with(context, request.session_id, observation)

    def CommandPose(self, request: sim_pb2.CommandPoseRequest, context: grpc.ServicerContext
                    ) -> sim_pb2.CommandPoseResponse:
        def command(s: Session) -> sim_pb2.CommandPoseResponse:
            return sim_pb2.CommandPoseResponse(ik_residual=command_target(s, request.target))
        return self._with(context, request.session_id, command)

    def CommandGripper(self, request: sim_pb2.CommandGripperRequest, context: grpc.ServicerContext
                       ) -> sim_pb2.Observation:
        def command(s: Session) -> sim_pb2.Observation:
            s.command_gripper(request.closed)
            return observation(s)
        return self._with(context, request.session_id, command)

    def Step(self, request: sim_pb2.StepRequest, context: grpc.ServicerContext) -> sim_pb2.Observation:
        def step(s: Session) -> sim_pb2.Observation:
            if request.HasField("target"):
                command_target(s, request.target)
            s.step(request.steps)
            return observation(s)
        return self._with(context, request.session_id, step)

    def Success(self, request: sim_pb2.SessionRequest, context: grpc.ServicerContext) -> sim_pb2.SuccessResponse:
        def success(s: Session) -> sim_pb2.SuccessResponse:
            subs = s.success()
            why = "" if subs[1] else s.shortfall()
            return sim_pb2.SuccessResponse(success=subs[1], subtask_success=subs, shortfall=why)
        return self._with(context, request.session_id, success)

    def Render(self, request: sim_pb2.RenderRequest, context: grpc.ServicerContext) -> sim_pb2.RenderResponse:
        return self._with(context, request.session_id,
                          lambda s: sim_pb2.RenderResponse(png=s.render_png(request.width or 320,
                                                                            request.height or 240)))

    def Close(self, request: sim_pb2.SessionRequest, context: grpc.ServicerContext) -> sim_pb2.CloseResponse:
        self._run(context, lambda: self.pool.close(request.session_id))
        return sim_pb2.CloseResponse()


def serve(pool: SessionPool, host: str, port: int, workers: int = 8,
          keys: Keys | None = None) -> tuple[grpc.Server, int]:
    """Start the gRPC server; returns it and the bound port (port 0 picks a free one). `keys`: who may call (every
    service but health checking needs a key; none given: the settings' from the environment)."""
    keys = keys if keys is not None else Keys.of(SimSettings())
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=workers), options=KEEPALIVE,
                         interceptors=[KeyInterceptor(keys)])
    sim_pb2_grpc.add_SimServiceServicer_to_server(SimServicer(pool), server)
    name = sim_pb2.DESCRIPTOR.services_by_name["SimService"].full_name
    health_servicer = add_health_and_reflection(server, [name])
    bound = server.add_insecure_port(f"{host}:{port}")
    server.start()
    for service in ("", name):
        health_servicer.set(service, SERVING)
    return server, bound
