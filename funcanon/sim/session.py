"""Sim sessions for remote clients (the sim service, the robot gateway): one isolated world per session, made
for a task at a level, driven by pose and gripper commands, and reclaimed after an idle timeout. Transport-free:
the gRPC and HTTP front-ends in `services/sim` only translate."""

from __future__ import annotations

import io
import threading
import time
import uuid
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from funcanon.objects.mesh_io import mesh_key, mesh_sha256
from funcanon.sim import splits
from funcanon.sim.camera import Camera
from funcanon.sim.tasks import POUR_THRESHOLD, TASKS, Scene, build_world, sample_scene, shortfall, succeeded
from funcanon.sim.world import World

MAX_STEPS_PER_CALL = 2400  # 10 s of simulated time


@dataclass
class ObjectState:
    name: str
    category: str
    role: str
    position: list[float]
    quat_xyzw: list[float]
    mesh_sha256: str
    mesh_key: str  # SHA-256 of the object's mesh as an OBJ file (Session.mesh_files): what services name it by


@dataclass
class SimObservation:
    session_id: str
    step: int
    sim_time: float
    ee_position: list[float]
    ee_quat_xyzw: list[float]
    gripper_opening: float
    held: str  # empty when nothing is held
    objects: list[ObjectState]


class SessionNotFound(KeyError):
    """No live session has this id (never made, closed, or reclaimed after its idle timeout)."""


@dataclass
class Session:
    """One client's world and scene; every call holds its lock (a world is driven by one thread at a time)."""

    id: str
    task: str
    level: str
    seed: int
    scene: Scene
    world: World
    touched: float = field(default_factory=time.monotonic)
    grasped: bool = False  # sub-task 1: the first role's object has been held
    lock: threading.Lock = field(default_factory=threading.Lock)
    _files: dict[str, tuple[str, bytes]] | None = None
    _array_sha: dict[str, str] = field(default_factory=dict)  # mesh_sha256 per object, hashed once

    def mesh_files(self) -> dict[str, tuple[str, bytes]]:
        """Each object's mesh as an OBJ file in its body frame, with the file's SHA-256 (made once)."""
        if self._files is None:
            self._files = {}
            for obj in self.scene.objects.values():
                text = obj.mesh.export(file_type="obj")
                data = text.encode() if isinstance(text, str) else bytes(text)
                self._files[obj.category] = (mesh_key(data), data)
        return self._files

    def observe(self) -> SimObservation:
        """The state a client sees: end-effector pose, gripper, what is held, every object's pose."""
        w = self.world
        pos, quat = w.ee_pose()
        objects = []
        files = self.mesh_files()
        for role, obj in self.scene.objects.items():
            p, q = w.pose(obj.category)
            if obj.category not in self._array_sha:
                self._array_sha[obj.category] = mesh_sha256(obj.mesh)
            objects.append(ObjectState(obj.category, obj.category, role, p.tolist(), q.tolist(),
                                       self._array_sha[obj.category], files[obj.category][0]))
        return SimObservation(self.id, w.steps, w.steps * w.time_step, pos.tolist(), quat.tolist(),
                              w.gripper_opening(), w.held() or "", objects)

    def command_pose(self, position: np.ndarray, quat_xyzw: np.ndarray) -> float:
        return self.world.command_pose(np.asarray(position, dtype=float), np.asarray(quat_xyzw, dtype=float))

    def command_gripper(self, closed: bool) -> None:
        self.world.command_gripper(closed)

    def step(self, n: int) -> None:
        if not 1 <= n <= MAX_STEPS_PER_CALL:
            raise ValueError(f"steps must be between 1 and {MAX_STEPS_PER_CALL}, got {n}")
        first = self.scene.objects[splits.roles(self.task)[0]].category
        for _ in range(n):
            self.world.step(1)
            self.grasped = self.grasped or self.world.held() == first

    def success(self, threshold: float = POUR_THRESHOLD) -> list[bool]:
        """[sub-task 1, task success] as the expert's episodes count them."""
        done = self.grasped and succeeded(self.world, self.scene, threshold)
        return [self.grasped, bool(done)]

    def shortfall(self, threshold: float = POUR_THRESHOLD) -> str:
        """Why `success` says no, in a line (ask when it does: this does not check it again)."""
        if not self.grasped:
            return f"the {self.scene.name(splits.roles(self.task)[0])} was never held"
        return shortfall(self.world, self.scene, threshold)

    def render_png(self, width: int = 320, height: int = 240) -> bytes:
        from PIL import Image

        if not (16 <= width <= 1280 and 16 <= height <= 960):
            raise ValueError("render size must be 16-1280 x 16-960 pixels")
        rgb = Camera(width=width, height=height).render(self.world)
        buf = io.BytesIO()
        Image.fromarray(rgb).save(buf, format="PNG")
        return buf.getvalue()


class SessionPool:
    """Live sessions by id, at most `max_sessions`; those idle for `idle_timeout_s` are closed by `reap`."""

    def __init__(self, max_sessions: int = 8, idle_timeout_s: float = 300.0,
                 on_create: Callable[[Session], None] | None = None) -> None:
        self.max_sessions, self.idle_timeout_s = max_sessions, idle_timeout_s
        self.on_create = on_create  # e.g. the service publishing the scene's mesh files
        self._sessions: dict[str, Session] = {}
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._sessions)

    def create(self, task: str, level: str = "pose", seed: int = 0, split: str = "test",
               categories: Mapping[str, str] | None = None) -> Session:
        """A new world for `task` at `level`, with the categories named per role (tasks.sample_scene); ValueError
        for an unknown task, level, split, role or category."""
        if task not in TASKS:
            raise ValueError(f"unknown task '{task}': choose one of {', '.join(TASKS)}")
        self.reap()
        with self._lock:
            if len(self._sessions) >= self.max_sessions:
                raise OverflowError(f"all {self.max_sessions} sim sessions are in use: close one or retry later")
        rng = np.random.default_rng(seed)
        scene = sample_scene(task, level, split, rng, categories)
        session = Session(uuid.uuid4().hex, task, level, seed, scene, build_world(scene, seed, rng))
        if self.on_create is not None:
            self.on_create(session)
        with self._lock:
            self._sessions[session.id] = session
        return session

    def get(self, session_id: str) -> Session:
        with self._lock:
            session = self._sessions.get(session_id)
        if session is None:
            raise SessionNotFound(f"no sim session '{session_id}' (closed, reclaimed after "
                                  f"{self.idle_timeout_s:.0f} s idle, or never made)")
        session.touched = time.monotonic()
        return session

    def close(self, session_id: str) -> None:
        with self._lock:
            session = self._sessions.pop(session_id, None)
        if session is None:
            raise SessionNotFound(f"no sim session '{session_id}'")
        with session.lock:
            session.world.close()

    def reap(self) -> int:
        """Close the sessions idle longer than the timeout; returns how many."""
        now = time.monotonic()
        with self._lock:
            idle = [s for s in self._sessions.values() if now - s.touched > self.idle_timeout_s]
            for s in idle:
                del self._sessions[s.id]
        for s in idle:
            with s.lock:
                s.world.close()
        return len(idle)

    def start_reaper(self, every_s: float = 10.0) -> threading.Event:
        """Reap idle sessions every `every_s` seconds in a daemon thread, until the returned event is set."""
        stop = threading.Event()

        def loop() -> None:
            while not stop.wait(every_s):
                self.reap()

        threading.Thread(target=loop, name="sim-session-reaper", daemon=True).start()
        return stop

    def close_all(self) -> None:
        for sid in list(self._sessions):
            self.close(sid)
