"""Sim service, HTTP mirror of SimService: sessions, observe, command, step, success, render. Transport only;
the work is funcanon.sim.session. `python -m services.sim` serves this and the gRPC server on one pool."""

from __future__ import annotations

from typing import Annotated

import numpy as np
from fastapi import FastAPI, Query, Request
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, Field

from funcanon.sim.session import MAX_STEPS_PER_CALL, Session, SessionPool, SimObservation
from services.common.app import create_service_app
from services.common.meshes import MeshStore
from services.sim.errors import EXPECTED, status_of
from services.sim.settings import SimSettings


class ResetRequest(BaseModel):
    task: str = Field(examples=["pour"])
    level: str = "pose"
    seed: int = Field(0, ge=0, le=2**31 - 1, description="the scene's draw (sim.proto's int32, as over gRPC)")
    split: str = "test"
    categories: dict[str, str] = Field(default_factory=dict, examples=[{"actor": "kettle", "target": "cup"}],
                                       description="role -> category a role must take, in place of the level's draw")


class PoseRequest(BaseModel):
    position: list[float] = Field(min_length=3, max_length=3, examples=[[0.1, 0.0, 0.3]])
    quat_xyzw: list[float] = Field(default=[1.0, 0.0, 0.0, 0.0], min_length=4, max_length=4)


class GripperRequest(BaseModel):
    closed: bool


class StepRequest(BaseModel):
    steps: int = Field(default=24, ge=1, le=MAX_STEPS_PER_CALL)


def publish_meshes(session: Session, meshes: MeshStore) -> None:
    """Store a new session's mesh files under their keys, so the aligner and the policy service find them."""
    for key, data in session.mesh_files().values():
        meshes.put(key, data, "obj")


def create_app(settings: SimSettings | None = None, pool: SessionPool | None = None) -> FastAPI:
    settings = settings or SimSettings()
    pool = pool or SessionPool(settings.max_sessions, settings.idle_timeout_s)
    app = create_service_app("sim", settings)
    app.state.pool = pool

    async def _expected(_: Request, exc: Exception) -> JSONResponse:
        http, _, message = status_of(exc)
        return JSONResponse({"detail": message}, status_code=http)

    for kind in EXPECTED:
        app.add_exception_handler(kind, _expected)

    def session(session_id: str) -> Session:
        return pool.get(session_id)

    @app.post("/sessions", status_code=201, responses={422: {"description": "unknown task, level or split"},
                                                       429: {"description": "all sessions in use"}})
    def reset(req: ResetRequest) -> SimObservation:
        """A new world for a task at a level; returns its first observation (with `session_id`)."""
        s = pool.create(req.task, req.level, req.seed, req.split, req.categories)
        with s.lock:
            return s.observe()

    @app.get("/sessions/{session_id}", responses={404: {"description": "no such session"}})
    def observe(session_id: str) -> SimObservation:
        s = session(session_id)
        with s.lock:
            return s.observe()

    @app.post("/sessions/{session_id}/pose", responses={404: {}, 422: {"description": "NaN or bad quaternion"}})
    def command_pose(session_id: str, req: PoseRequest) -> dict[str, float]:
        """Set an end-effector pose target (IK); `ik_residual` is large when it is out of reach."""
        s = session(session_id)
        with s.lock:
            return {"ik_residual": s.command_pose(np.array(req.position), np.array(req.quat_xyzw))}

    @app.post("/sessions/{session_id}/gripper", responses={404: {}})
    def command_gripper(session_id: str, req: GripperRequest) -> SimObservation:
        s = session(session_id)
        with s.lock:
            s.command_gripper(req.closed)
            return s.observe()

    @app.post("/sessions/{session_id}/step", responses={404: {}})
    def step(session_id: str, req: StepRequest) -> SimObservation:
        """Advance the physics (1/240 s a step)."""
        s = session(session_id)
        with s.lock:
            s.step(req.steps)
            return s.observe()

    @app.get("/sessions/{session_id}/success", responses={404: {}})
    def success(session_id: str) -> dict[str, object]:
        s = session(session_id)
        with s.lock:
            subs = s.success()
            why = "" if subs[1] else s.shortfall()
        return {"success": subs[1], "subtask_success": subs, "shortfall": why}

    @app.get("/sessions/{session_id}/render.png", response_class=Response, responses={404: {}, 422: {}})
    def render(session_id: str, width: Annotated[int, Query(ge=16, le=1280)] = 320,
               height: Annotated[int, Query(ge=16, le=960)] = 240) -> Response:
        s = session(session_id)
        with s.lock:
            return Response(s.render_png(width, height), media_type="image/png")

    @app.delete("/sessions/{session_id}", status_code=204, responses={404: {}})
    def close(session_id: str) -> Response:
        pool.close(session_id)
        return Response(status_code=204)

    return app


app = create_app()
