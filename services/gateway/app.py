"""Gateway service: POST /tasks runs an instruction on a robot (the sim, or a Franka) over the other services;
GET /tasks/{id} and its server-sent event stream follow it; POST /tasks/{id}/cancel, POST /estop and POST
/estop/reset stop it.
Transport only: the task is services.gateway.runner, the control loop and safety layer funcanon.robot."""

from __future__ import annotations

import asyncio
import base64
import binascii
import json
import math
import secrets
import threading
from collections.abc import AsyncIterator
from typing import Annotated, Any, Literal

import httpx
from fastapi import APIRouter, Depends, FastAPI, HTTPException, Request
from fastapi.responses import StreamingResponse
from prometheus_client import Gauge
from pydantic import BaseModel, Field, field_validator, model_validator

from funcanon.objects import FORMATS, MeshError, load_mesh
from funcanon.objects.mesh_io import MESH_KEY, mesh_key
from services.common.app import create_service_app
from services.gateway.runner import TERMINAL, PartMissing, Task, TaskFailed, TaskRunner
from services.gateway.settings import GatewaySettings


class ObjectPose(BaseModel):
    position: list[float] = Field(min_length=3, max_length=3, description="m, in the robot's base frame")
    quat_xyzw: list[float] = Field(min_length=4, max_length=4)

    @field_validator("position", "quat_xyzw")
    @classmethod
    def finite(cls, v: list[float]) -> list[float]:
        if not all(math.isfinite(x) for x in v):
            raise ValueError("must be finite numbers")
        return v

    @field_validator("quat_xyzw")
    @classmethod
    def unit(cls, v: list[float]) -> list[float]:
        norm = math.sqrt(sum(x * x for x in v))
        if norm < 1e-6:
            raise ValueError("a quaternion of length 0 is no rotation")
        return [x / norm for x in v]


MAX_MESH_MB = 50  # as the aligner's upload limit


class SceneObject(BaseModel):
    name: str = Field(min_length=1, max_length=80)
    category: str = Field(min_length=1, max_length=80)
    mesh_key: str | None = Field(None, pattern=MESH_KEY.pattern, description="the SHA-256 of the mesh file, the "
                                 "key the aligner stores it under once POST /align had it")
    mesh: bytes | None = Field(None, description="or the mesh file itself, base64; the gateway gives it to the "
                                                 "aligner")
    mesh_format: Literal[FORMATS] | None = Field(None, description="the uploaded file's format")  # type: ignore[valid-type]
    pose: ObjectPose | None = Field(None, description="where the object stands, registered once (franka driver)")

    @field_validator("mesh", mode="before")
    @classmethod
    def base64_file(cls, v: Any) -> bytes | None:
        if v is None:
            return None
        try:
            data = base64.b64decode(v, validate=True)
        except (binascii.Error, TypeError, ValueError):
            raise ValueError("mesh must be the file's bytes in base64") from None
        if len(data) > MAX_MESH_MB * 1e6:
            raise ValueError(f"the mesh file is over {MAX_MESH_MB} MB")
        return data

    @model_validator(mode="after")
    def one_mesh(self) -> SceneObject:
        if (self.mesh_key is None) == (self.mesh is None):
            raise ValueError(f"scene object '{self.name}': give its mesh_key or the mesh file (mesh, base64), one "
                             "of them")
        if self.mesh is not None and self.mesh_format is None:
            raise ValueError(f"scene object '{self.name}': mesh_format is needed with the mesh ({', '.join(FORMATS)})")
        return self

    def uploaded(self) -> tuple[str, bytes, str] | None:
        """(key, bytes, format) of an uploaded mesh, once it loads as a mesh (HTTPException 422 if not)."""
        if self.mesh is None or self.mesh_format is None:
            return None
        try:
            load_mesh(self.mesh, self.mesh_format)
        except MeshError as e:
            raise HTTPException(422, f"scene object '{self.name}': its mesh does not load: {e}") from None
        return mesh_key(self.mesh), self.mesh, self.mesh_format


class SimOptions(BaseModel):
    task: Literal["put_in", "pour", "water"] | None = Field(None, description="default: from the plan's last verb")
    level: Literal["pose", "instance", "category"] = "pose"
    seed: int = Field(0, ge=0, le=2**31 - 1)


class TaskRequest(BaseModel):
    instruction: str = Field(min_length=1, max_length=2000)
    scene: list[SceneObject] | None = Field(None, max_length=20, description="the objects in front of a real robot, "
                                            "each with its pose; the sim driver brings its own scene")
    driver: Literal["sim", "franka"] = "sim"
    sim: SimOptions = SimOptions(task=None, level="pose", seed=0)
    policy_seed: int | None = Field(None, ge=0, le=2**63 - 1, description="the policy's sampling noise for the "
                                    "task (each chunk's is drawn from it, its step and its number); default: a new "
                                    "one each task, given back in the task's record so that a run can be repeated")


class Tasks:
    """The gateway's tasks and their runners, and the e-stop's latch: what every route works on."""

    def __init__(self, settings: GatewaySettings, refusals: Gauge) -> None:
        self.settings, self.refusals = settings, refusals
        self.tasks: dict[str, Task] = {}
        self.runners: dict[str, TaskRunner] = {}
        self.estopped = threading.Event()
        self.starting = threading.Lock()

    def running(self) -> list[Task]:
        return [t for t in self.tasks.values() if t.status not in TERMINAL]

    def get(self, task_id: str) -> Task:
        if task_id not in self.tasks:
            raise HTTPException(404, f"no task {task_id}")
        return self.tasks[task_id]

    def start(self, req: TaskRequest) -> Task:
        """A new task from the request, running on its own thread; 409 while the robot is busy or stopped."""
        with self.starting:  # one at a time: a real task's preflight takes a while, and the robot takes one task
            return self._start(req)

    def _start(self, req: TaskRequest) -> Task:
        if self.estopped.is_set():
            raise HTTPException(409, "the e-stop is engaged: POST /estop/reset first")
        if len(self.running()) >= self.settings.max_tasks:
            raise HTTPException(409, f"a task is already running on the robot ({self.running()[0].id})")
        scene: list[dict[str, Any]] = []
        meshes: dict[str, tuple[bytes, str]] = {}
        for o in (req.scene or []) if req.driver == "franka" else []:  # the sim brings its own scene
            key, upload = o.mesh_key, o.uploaded()
            if upload is not None:
                key, data, fmt = upload
                meshes[key] = data, fmt
            scene.append({**o.model_dump(exclude={"mesh", "mesh_format"}), "mesh_key": key})
        task = Task(req.instruction, req.driver, req.sim.model_dump(), scene, meshes,
                    policy_seed=secrets.randbits(63) if req.policy_seed is None else req.policy_seed)
        runner = TaskRunner(task, self.settings, self.estopped)
        self.preflight(runner)
        self.tasks[task.id] = task
        self.runners[task.id] = runner
        runner.start()
        return task

    @staticmethod
    def preflight(runner: TaskRunner) -> None:
        """A task is planned before it is accepted (422 at once for an instruction the decomposer refuses), and a
        real robot's is aligned too: 409 where an object lacks the part a step needs, 422 where a mesh is refused,
        503 where a service cannot be reached."""
        try:
            runner.preflight()
        except (TaskFailed, httpx.HTTPError) as e:
            runner.close()
            if isinstance(e, PartMissing):
                raise HTTPException(409, str(e)) from None
            if isinstance(e, TaskFailed):
                raise HTTPException(422, str(e)) from None
            raise HTTPException(503, f"a service could not be reached: {type(e).__name__}: {e}") from None

    def public(self, task_id: str) -> dict[str, Any]:
        task = self.get(task_id)
        loop = self.runners[task_id].loop
        if loop is not None:
            for reason, n in loop.safety.counts.items():
                self.refusals.labels(reason).set(n)
        return task.public()

    def estop(self) -> None:
        for r in self.runners.values():  # the loops hold first; then the runners see the latch and end their tasks
            if r.loop is not None and r.task.status not in TERMINAL:
                r.loop.estop()
        self.estopped.set()


def _tasks(request: Request) -> Tasks:
    return request.app.state.tasks


Registry = Annotated[Tasks, Depends(_tasks)]
router = APIRouter()


@router.post("/tasks", status_code=202, responses={409: {}, 422: {}, 503: {}})
def create(tasks: Registry, req: TaskRequest) -> dict[str, Any]:
    """Start a task; answers its id at once (follow it with GET /tasks/{id})."""
    if req.driver == "franka":
        if not req.scene or any(o.pose is None for o in req.scene):
            raise HTTPException(422, "the franka driver needs the scene: every object with its name, category, "
                                     "mesh_key and pose in the robot's base frame (nothing tracks them)")
        if len({o.name for o in req.scene}) != len(req.scene):
            raise HTTPException(422, "the scene's object names must differ")
    task = tasks.start(req)
    return {"id": task.id, "status": task.status, "url": f"/tasks/{task.id}"}


@router.get("/tasks/{task_id}", responses={404: {}})
def status(tasks: Registry, task_id: str) -> dict[str, Any]:
    """Status, current step, plan, events and failure reason."""
    return tasks.public(task_id)


@router.get("/tasks/{task_id}/events", responses={404: {}})
async def events(tasks: Registry, task_id: str) -> StreamingResponse:
    """The task's events as server-sent events, until it ends."""
    task = tasks.get(task_id)

    async def stream() -> AsyncIterator[str]:
        sent = 0
        while True:
            for e in task.events[sent:]:
                yield f"event: {e['event']}\ndata: {json.dumps(e)}\n\n"
            sent = len(task.events)
            if task.status in TERMINAL and sent == len(task.events):
                return
            await asyncio.sleep(0.05)

    return StreamingResponse(stream(), media_type="text/event-stream")


@router.post("/tasks/{task_id}/cancel", responses={404: {}})
def cancel(tasks: Registry, task_id: str) -> dict[str, Any]:
    task = tasks.get(task_id)
    task.cancel.set()
    return {"id": task.id, "status": task.status}


@router.post("/estop")
def estop(tasks: Registry) -> dict[str, Any]:
    """Stop all motion within one control cycle; latched until POST /estop/reset."""
    tasks.estop()
    return {"estop": True}


@router.post("/estop/reset")
def estop_reset(tasks: Registry) -> dict[str, Any]:
    tasks.estopped.clear()
    return {"estop": False}


def create_app(settings: GatewaySettings | None = None) -> FastAPI:
    settings = settings or GatewaySettings()
    app = create_service_app("gateway", settings)
    registry = app.state.metrics.registry
    refusals = Gauge("funcanon_gateway_refused_commands", "commands the safety layer refused or slowed, by reason",
                     ["reason"], registry=registry)
    tasks = app.state.tasks = Tasks(settings, refusals)
    Gauge("funcanon_gateway_estop_engaged", "1 while the e-stop is latched", registry=registry).set_function(
        lambda: float(tasks.estopped.is_set()))
    app.include_router(router)
    return app


app = create_app()
