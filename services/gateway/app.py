"""Gateway service: POST /tasks runs an instruction on a robot (the sim, or a Franka) over the other services;
GET /tasks/{id} and its server-sent event stream follow it; POST /tasks/{id}/cancel, POST /estop and POST
/estop/reset stop it.
Transport only: the task is services.gateway.runner, the control loop and safety layer funcanon.robot."""

from __future__ import annotations

import asyncio
import base64
import binascii
import collections
import hashlib
import json
import math
import secrets
import threading
import time
from collections.abc import AsyncIterator, Callable
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, FastAPI, HTTPException, Query, Request
from fastapi.responses import StreamingResponse
from prometheus_client import Gauge
from pydantic import BaseModel, Field, field_validator, model_validator

from funcanon.objects import FORMATS, MeshError, load_mesh
from funcanon.objects.mesh_io import MESH_KEY, mesh_key
from services.common.app import create_service_app, given_key, require_operator
from services.gateway.history import TaskHistory
from services.gateway.runner import TERMINAL, PartMissing, ServiceUnreachable, Task, TaskFailed, TaskRunner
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


class RateLimit:
    """At most `per_minute` calls per key in any 60 s (a sliding window)."""

    def __init__(self, per_minute: int, clock: Callable[[], float] = time.monotonic) -> None:
        self.per_minute, self.clock = per_minute, clock
        self.calls: dict[str, collections.deque[float]] = {}
        self.lock = threading.Lock()

    def take(self, key: str) -> float | None:
        """None where the call may go; else the seconds until it may."""
        now = self.clock()
        with self.lock:
            if len(self.calls) > 10_000:  # keys that made no call for a minute are forgotten (memory stays bounded)
                self.calls = {k: c for k, c in self.calls.items() if c and now - c[-1] < 60.0}
            calls = self.calls.setdefault(hashlib.sha256(key.encode()).hexdigest(), collections.deque())
            while calls and now - calls[0] >= 60.0:
                calls.popleft()
            if len(calls) >= self.per_minute:
                return 60.0 - (now - calls[0])
            calls.append(now)
            return None


class Tasks:
    """The gateway's tasks: those running (with their runners) in memory, the finished ones' records in the task
    history (Redis); and the e-stop's latch. What every route works on."""

    def __init__(self, settings: GatewaySettings, refusals: Gauge, history: TaskHistory) -> None:
        self.settings, self.refusals, self.history = settings, refusals, history
        self.tasks: dict[str, Task] = {}  # running, or about to be recorded
        self.runners: dict[str, TaskRunner] = {}
        self.estopped = threading.Event()
        self.starting = threading.Lock()
        self.lock = threading.Lock()
        self.rate = RateLimit(settings.tasks_per_minute)

    def running(self) -> list[Task]:
        with self.lock:
            return [t for t in self.tasks.values() if t.status not in TERMINAL]

    def live(self, task_id: str) -> Task | None:
        with self.lock:
            return self.tasks.get(task_id)

    def record(self, task_id: str) -> dict[str, Any]:
        """A task's public record: the live task's, or the history's; 404 where neither has it."""
        task = self.live(task_id)
        if task is not None:
            return self.public(task)
        record = self.history.get(task_id) if len(task_id) <= 64 else None
        if record is None:
            raise HTTPException(404, f"no task {task_id}")
        return record

    def start(self, req: TaskRequest) -> Task:
        """A new task from the request, running on its own thread; 409 while the robot is busy or stopped."""
        with self.starting:  # one at a time: a real task's preflight takes a while, and the robot takes one task
            return self._start(req)

    def _start(self, req: TaskRequest) -> Task:
        if self.estopped.is_set():
            raise HTTPException(409, "the e-stop is engaged: POST /estop/reset first")
        busy = self.running()
        if len(busy) >= self.settings.max_tasks:
            raise HTTPException(409, f"a task is already running on the robot ({busy[0].id})")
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
        runner = TaskRunner(task, self.settings, self.estopped, on_end=self.finished)
        self.preflight(runner)
        with self.lock:
            self.tasks[task.id] = task
            self.runners[task.id] = runner
        runner.start()
        return task

    def finished(self, task: Task) -> None:
        """A task ended: its record goes to the history, then it and its runner leave memory."""
        self.history.put(self.public(task))
        with self.lock:
            self.tasks.pop(task.id, None)
            self.runners.pop(task.id, None)

    @staticmethod
    def preflight(runner: TaskRunner) -> None:
        """A task is planned before it is accepted (422 at once for an instruction the decomposer refuses), and a
        real robot's is aligned too: 409 where an object lacks the part a step needs, 422 where a mesh is refused,
        503 where a service cannot be reached."""
        try:
            runner.preflight()
        except TaskFailed as e:
            runner.close()
            code = 409 if isinstance(e, PartMissing) else 503 if isinstance(e, ServiceUnreachable) else 422
            raise HTTPException(code, str(e)) from None

    def public(self, task: Task) -> dict[str, Any]:
        runner = self.runners.get(task.id)
        loop = runner.loop if runner is not None else None
        if loop is not None:
            for reason, n in loop.safety.counts.items():
                self.refusals.labels(reason).set(n)
        return task.public()

    def estop(self) -> None:
        with self.lock:
            runners = list(self.runners.values())
        for r in runners:  # the loops hold first; then the runners see the latch and end their tasks
            if r.loop is not None and r.task.status not in TERMINAL:
                r.loop.estop()
        self.estopped.set()


def _tasks(request: Request) -> Tasks:
    return request.app.state.tasks


Registry = Annotated[Tasks, Depends(_tasks)]
router = APIRouter()


@router.post("/tasks", status_code=202, responses={403: {}, 409: {}, 422: {}, 503: {}})
def create(tasks: Registry, req: TaskRequest, request: Request) -> dict[str, Any]:
    """Start a task; answers its id at once (follow it with GET /tasks/{id}). A task on the real robot needs the
    operator key."""
    if req.driver == "franka":
        require_operator(request, "a task on the real robot (driver franka)")
        if not req.scene or any(o.pose is None for o in req.scene):
            raise HTTPException(422, "the franka driver needs the scene: every object with its name, category, "
                                     "mesh_key and pose in the robot's base frame (nothing tracks them)")
        if len({o.name for o in req.scene}) != len(req.scene):
            raise HTTPException(422, "the scene's object names must differ")
    wait = tasks.rate.take(given_key(request))
    if wait is not None:
        raise HTTPException(429, f"more than {tasks.settings.tasks_per_minute} tasks a minute with this key: try "
                                 f"again in {math.ceil(wait)} s", headers={"Retry-After": str(math.ceil(wait))})
    task = tasks.start(req)
    return {"id": task.id, "status": task.status, "url": f"/tasks/{task.id}"}


# the read routes run on the event loop, not the thread pool: under a flood of polls, dozens of threads would
# contend for the GIL with the control loop's (their Redis reads are short, with a timeout)
@router.get("/tasks", responses={200: {}})
async def recent(tasks: Registry, limit: Annotated[int, Query(ge=1, le=1000)] = 50) -> dict[str, Any]:
    """The ids of the tasks running and of those kept in the history, newest first."""
    running = [t.id for t in tasks.running()]
    return {"running": running, "finished": [i for i in tasks.history.ids() if i not in running][:limit]}


@router.get("/tasks/{task_id}", responses={404: {}})
async def status(tasks: Registry, task_id: str) -> dict[str, Any]:
    """Status, current step, plan, events and failure reason (a finished task's from the history)."""
    return tasks.record(task_id)


@router.get("/tasks/{task_id}/events", responses={404: {}})
async def events(tasks: Registry, task_id: str) -> StreamingResponse:
    """The task's events as server-sent events, until it ends."""
    task = tasks.live(task_id)
    record = tasks.record(task_id) if task is None else None

    async def stream() -> AsyncIterator[str]:
        sent = 0
        while True:
            now = task.events if task is not None else record["events"]  # type: ignore[index]
            for e in now[sent:]:
                yield f"event: {e['event']}\ndata: {json.dumps(e)}\n\n"
            sent = len(now)
            if (task is None or task.status in TERMINAL) and sent == len(now):
                return
            await asyncio.sleep(0.05)

    return StreamingResponse(stream(), media_type="text/event-stream")


@router.post("/tasks/{task_id}/cancel", responses={404: {}})
def cancel(tasks: Registry, task_id: str) -> dict[str, Any]:
    """Ask a running task to stop (a finished one is left as it ended)."""
    task = tasks.live(task_id)
    if task is None:
        record = tasks.record(task_id)
        return {"id": record["id"], "status": record["status"]}
    task.cancel.set()
    return {"id": task.id, "status": task.status}


@router.post("/estop")
def estop(tasks: Registry) -> dict[str, Any]:
    """Stop all motion within one control cycle; latched until POST /estop/reset."""
    tasks.estop()
    return {"estop": True}


@router.post("/estop/reset", responses={403: {}})
def estop_reset(tasks: Registry, request: Request) -> dict[str, Any]:
    """Release the latched e-stop (the operator key)."""
    require_operator(request, "releasing the e-stop")
    tasks.estopped.clear()
    return {"estop": False}


def create_app(settings: GatewaySettings | None = None) -> FastAPI:
    settings = settings or GatewaySettings()
    history = TaskHistory(settings.redis_url, settings.task_ttl_s, settings.task_history)
    app = create_service_app("gateway", settings, readiness={"redis": history.store.ping},
                             optional=frozenset({"redis"}), body_limits={"/tasks": settings.max_task_mb * 1_000_000})
    registry = app.state.metrics.registry
    refusals = Gauge("funcanon_gateway_refused_commands", "commands the safety layer refused or slowed, by reason",
                     ["reason"], registry=registry)
    tasks = app.state.tasks = Tasks(settings, refusals, history)
    Gauge("funcanon_gateway_estop_engaged", "1 while the e-stop is latched", registry=registry).set_function(
        lambda: float(tasks.estopped.is_set()))
    app.include_router(router)
    return app


app = create_app()
