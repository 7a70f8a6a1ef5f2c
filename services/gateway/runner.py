"""One task on the gateway: the decomposer's plan, and the step machine (funcanon.rollout) run on the robot's
control loop (`PacedBody`) with the aligner's frames and chunks streamed from the policy service
(`ServicePolicy`). This module holds the transport, the task and its events; the loop is the library's. Every way
a task ends (success, a failed check, a service error, cancel, e-stop) leaves it in a terminal state with a
reason."""

from __future__ import annotations

import logging
import queue
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import grpc
import httpx
import numpy as np
import trimesh

from funcanon.geometry import matrix
from funcanon.objects import MeshError, load_mesh
from funcanon.policy.chunking import ActionChunk
from funcanon.robot.camera import RealSenseCamera, load_camera_pose
from funcanon.robot.control import ControlLoop, error_text
from funcanon.robot.franka import FrankaDriver
from funcanon.robot.safety import Limits, SafetyLayer
from funcanon.robot.scene import RegisteredScene, TrackedScene
from funcanon.rollout.paced import PacedBody, Pacing
from funcanon.rollout.steps import LoopSettings, RolloutFailed, StepFrames, run_plan
from funcanon.schemas import GRIPPER, AVOStep, Plan
from funcanon.sim.tasks import scene_categories
from services.common.auth import Keys, http_headers, keyed_channel
from services.common.grpc_setup import KEEPALIVE
from services.gateway.drivers import FrankaTaskDriver, SceneItem, SimDriver
from services.gateway.settings import GatewaySettings
from services.gen.funcanon.v1 import policy_pb2, policy_pb2_grpc
from services.policy.convert import from_proto

log = logging.getLogger("funcanon.gateway")
TASK_OF_VERB = {"pour": "pour", "water": "water", "place": "put_in", "insert": "put_in"}  # the sim task a plan needs
TERMINAL = ("succeeded", "completed", "failed", "cancelled")  # completed: ran to its end, no sensor checked it


def chunk_seed(policy_seed: int, step: int, attempt: int, k: int) -> int:
    """The policy's noise seed for chunk `k` of an attempt at plan step `step`: its own for every chunk of every task
    (the same seed for every task's k-th chunk would draw one sample of the policy's noise over and over, and a
    grasp run again would repeat its miss), and the same again for a task given the same `policy_seed`."""
    return int(np.random.SeedSequence([policy_seed, step, attempt, k]).generate_state(1, np.uint64)[0] >> 1)


def _names_in(plan: Plan, scene: dict[str, SceneItem]) -> bool:
    """Whether every object the plan names is in the scene (the gripper aside)."""
    return all(n in scene for s in plan.steps for n in (s.actor, s.object) if n != GRIPPER)


def policy_failed(target: str, error: Exception) -> str:
    """A task's reason when the policy service at `target` failed a call."""
    return f"the policy service at {target} failed: {error_text(error)}"


class TaskFailed(RolloutFailed):
    """The task could not go on; the message is its failure reason."""


class ServiceUnreachable(TaskFailed):
    """A service the task needs did not answer (the message names it)."""


class PartMissing(TaskFailed):
    """The aligner recognised no part of a scene object that a step of the plan needs (the frame would be a
    guess)."""


@dataclass
class Task:
    instruction: str
    driver: str
    sim: dict[str, Any]
    scene: list[dict[str, Any]] = field(default_factory=list)  # the franka driver's objects, with their poses
    # key -> (file, format) of the meshes uploaded with the task that the aligner has not had yet (sent with their
    # first frame; none is kept once the task ends)
    meshes: dict[str, tuple[bytes, str]] = field(default_factory=dict)
    policy_seed: int = 0  # the task's sampling noise, from which each chunk's is drawn (chunk_seed)
    id: str = field(default_factory=lambda: uuid.uuid4().hex[:16])
    status: str = "queued"
    step: int | None = None
    failure: str | None = None
    plan: Plan | None = None
    events: list[dict[str, Any]] = field(default_factory=list)
    subtask_success: list[bool] = field(default_factory=list)
    created: float = field(default_factory=time.time)
    cancel: threading.Event = field(default_factory=threading.Event)
    changed: threading.Condition = field(default_factory=threading.Condition)

    def event(self, kind: str, **data: Any) -> None:
        with self.changed:
            self.events.append({"seq": len(self.events), "t": round(time.time(), 3), "event": kind, **data})
            self.changed.notify_all()

    def public(self) -> dict[str, Any]:
        return {"id": self.id, "instruction": self.instruction, "driver": self.driver,
                "policy_seed": self.policy_seed, "status": self.status, "created": self.created,
                "step": self.step, "failure": self.failure,
                "plan": [] if self.plan is None else [s.model_dump() for s in self.plan.steps],
                "subtask_success": self.subtask_success, "events": self.events}


class ServiceSession:
    """One plan step over the services: the aligner's frames, and a StreamActions call to the policy service that
    answers each observation with a chunk (each within `chunk_timeout_s`)."""

    def __init__(self, owner: ServicePolicy, step: AVOStep) -> None:
        self.owner, self.step = owner, step
        scene = owner.scene
        if step.object not in scene or (step.actor != GRIPPER and step.actor not in scene):
            raise TaskFailed(f"step {step.step}: the plan names an object the scene does not have")
        self.obj = scene[step.object]
        self.actor = None if step.actor == GRIPPER else scene[step.actor]
        o_frame, o_symmetric = owner.runner.frame(self.obj, step.action, "passive")
        a_frame = None if self.actor is None else owner.runner.frame(self.actor, step.action, "active")[0]
        self.frames = StepFrames(o_frame, o_symmetric, a_frame)
        self.stream: Any = None  # the attempt's StreamActions call, its requests and chunks (`_open_stream`)
        self.requests: queue.Queue[policy_pb2.PolicyObservation | None]
        self.chunks: queue.Queue[policy_pb2.ActionChunk | Exception]

    def _open_stream(self) -> None:
        """A StreamActions call for one attempt at the step, read on a thread of its own."""
        requests: queue.Queue[policy_pb2.PolicyObservation | None] = queue.Queue()
        chunks: queue.Queue[policy_pb2.ActionChunk | Exception] = queue.Queue()

        def outgoing() -> Iterator[policy_pb2.PolicyObservation]:
            while (item := requests.get()) is not None:
                yield item

        # the stream's deadline is wall time and the step's limit the robot's, which a slow sim keeps behind the
        # wall's: ten times the limit allows a sim down to a tenth of real time (each chunk has its own timeout)
        stream = self.owner.stub.StreamActions(outgoing(), timeout=10 * self.owner.s.step_limit_s + 30)

        def read() -> None:
            try:
                for c in stream:
                    chunks.put(c)
            except grpc.RpcError as e:
                chunks.put(e)
                loop = self.owner.runner.loop
                if e.code() != grpc.StatusCode.CANCELLED and self.stream is stream and loop is not None:
                    # the policy went away mid-attempt: stop carrying out its last chunk now, not when the next
                    # one is asked for
                    loop.abort(policy_failed(self.owner.s.policy_target, e))

        threading.Thread(target=read, daemon=True).start()
        self.stream, self.requests, self.chunks = stream, requests, chunks

    def chunk(self, poses: np.ndarray, attempt: int, k: int) -> ActionChunk:
        obj, actor, s = self.obj, self.actor, self.owner.s
        if self.stream is None:
            self._open_stream()
        self.requests.put(policy_pb2.PolicyObservation(
            relative_pose=poses.ravel().tolist(), verb=self.step.action, object_mesh_key=obj.mesh_key,
            actor_mesh_key="" if actor is None else actor.mesh_key, object_category=obj.category,
            actor_category="" if actor is None else actor.category, timestamp=time.time(), step_index=k,
            seed=chunk_seed(self.owner.policy_seed, self.step.step, attempt, k)))
        try:
            answer = self.chunks.get(timeout=s.chunk_timeout_s)
        except queue.Empty:
            raise TaskFailed(f"the policy sent no chunk within {s.chunk_timeout_s:.0f} s") from None
        if isinstance(answer, grpc.RpcError):
            raise TaskFailed(policy_failed(s.policy_target, answer))
        if isinstance(answer, Exception):
            raise answer
        try:
            return from_proto(answer)
        except ValueError as e:
            raise TaskFailed(f"the policy sent a malformed chunk: {e}") from None

    def end_attempt(self) -> None:
        """The attempt's chunks are all in: the stream ends."""
        if self.stream is not None:
            self.requests.put(None)
            self.stream = None

    def close(self, failed: bool) -> None:
        if self.stream is not None:
            self.stream.cancel()  # the step failed: nothing more is wanted, however far the server is
            self.end_attempt()


class ServicePolicy:
    """The step machine's policy over the services: frames from the aligner (the task's uploads sent with their
    first frame), chunks from the policy service."""

    def __init__(self, runner: TaskRunner, scene: dict[str, SceneItem]) -> None:
        self.runner, self.scene, self.s = runner, scene, runner.s
        self.stub, self.policy_seed = runner.policy, runner.task.policy_seed

    def open(self, step: AVOStep) -> ServiceSession:
        return ServiceSession(self, step)


class TaskRunner:
    """Runs one task in its own thread. `loop` is the task's control loop while it runs (the e-stop reaches it)."""

    def __init__(self, task: Task, settings: GatewaySettings, estopped: threading.Event,
                 on_end: Callable[[Task], None] | None = None) -> None:
        self.task, self.s, self.estopped, self.on_end = task, settings, estopped, on_end
        self.loop: ControlLoop | None = None
        self.info = policy_pb2.PolicyInfo()  # the served checkpoint's configuration, asked for when the task starts
        self.key = Keys.of(settings).outgoing()  # the gateway calls the other services with its client key
        self.http = httpx.Client(timeout=60, headers=http_headers(self.key))
        self.frames: dict[tuple[str, str, str], tuple[np.ndarray, bool]] = {}  # (mesh key, verb, role) -> frame
        self.policy_channel = keyed_channel(settings.policy_target, self.key, KEEPALIVE)
        self.policy = policy_pb2_grpc.PolicyServiceStub(self.policy_channel)

    def start(self) -> threading.Thread:
        thread = threading.Thread(target=self.run, name=f"task-{self.task.id}", daemon=True)
        thread.start()
        return thread

    def _set(self, status: str, failure: str | None = None) -> None:
        self.task.status, self.task.failure = status, failure
        self.task.event("status", status=status, failure=failure)

    def _driver(self) -> SimDriver | FrankaTaskDriver:
        """The task's robot and scene: a sim session with the scene the plan names, or the real arm."""
        if self.task.driver == "franka":
            items = self._items()
            objects = self._real_scene(items, {o["name"]: matrix(np.array(o["pose"]["position"]),
                                                                 np.array(o["pose"]["quat_xyzw"]))
                                               for o in self.task.scene})
            try:
                arm = FrankaDriver(self.s.franka_host, self.s.franka_realtime_ignore, self.s.franka_dynamics_factor)
            except Exception as e:  # franky's network and control errors have no common base
                objects.close()
                raise TaskFailed(f"could not connect to the Franka at {self.s.franka_host}: {e}") from None
            return FrankaTaskDriver(arm, items, objects)
        assert self.task.plan is not None
        steps = [s.model_dump() for s in self.task.plan.steps]
        task_name = self.task.sim.get("task") or TASK_OF_VERB.get(steps[-1]["action"])
        if task_name is None:
            raise TaskFailed(f"the sim has no task for the verb '{steps[-1]['action']}'")
        return SimDriver(self.s.sim_target, task_name, self.task.sim.get("level", "pose"),
                         int(self.task.sim.get("seed", 0)), self.s.rate_hz, scene_categories(task_name, steps),
                         key=self.key)

    def _settings(self) -> LoopSettings:
        i = self.info
        return LoopSettings(i.obs_horizon, i.n_action_steps, i.symmetric_yaw, self.s.step_limit_s,
                            self.s.grasp_attempts)

    def _pacing(self) -> Pacing:
        s = self.s
        return Pacing(s.rate_hz, s.lead_s, s.chunk_ahead_s, s.settle_s, s.settle_mm, s.back_off_speed)

    def _emit(self, kind: str, **data: Any) -> None:
        if kind == "step":
            self.task.step = data["step"]
        self.task.event(kind, **data)

    def run(self) -> None:
        driver: SimDriver | FrankaTaskDriver | None = None
        outcome: tuple[str, str | None] = ("failed", "internal error: the task ended without an outcome")
        try:
            self._set("running")
            # the sim's scene is made from the plan (its categories); a real scene's names are the user's
            names = [o["name"] for o in self.task.scene] if self.task.driver == "franka" else None
            self.task.plan = plan = self.task.plan or self._decompose(names)
            driver = self._driver()
            try:
                self.info = self.policy.Info(policy_pb2.InfoRequest(), timeout=self.s.chunk_timeout_s)
            except grpc.RpcError as e:
                raise TaskFailed(policy_failed(self.s.policy_target, e)) from None
            scene = {o.name: o for o in driver.scene}
            if names is None and not _names_in(plan, scene):  # a role the instruction left to the sim's draw
                self.task.plan = plan = self._decompose([o.category for o in driver.scene])
            self.task.event("plan", steps=[s.model_dump() for s in plan.steps],
                            scene={n: o.category for n, o in scene.items()})
            self.loop = ControlLoop(driver, SafetyLayer(self._limits()), self.s.rate_hz, self.s.watchdog_ms,
                                    self.s.loop_priority)
            self.loop.start()
            body = PacedBody(driver, self.loop, self._pacing(), self._check)
            result = run_plan(plan.steps, body, ServicePolicy(self, scene), self._settings(), self._emit)
            if result.failure is not None:
                raise TaskFailed(result.failure)
            self.task.subtask_success, why = driver.success()
            ok = bool(self.task.subtask_success and self.task.subtask_success[-1])
            if not driver.checks_success:
                outcome = ("completed", None)
                self.task.event("unchecked", reason=why)
            elif ok:
                outcome = ("succeeded", None)
            else:
                outcome = ("failed", f"the task's success check failed in the sim: {why}")
        except RolloutFailed as e:
            outcome = ("cancelled" if self.task.cancel.is_set() else "failed", str(e))
        except grpc.RpcError as e:  # the sim's, as the driver was made (its calls in the loop say so themselves)
            outcome = ("failed", f"the sim service at {self.s.sim_target} failed: {error_text(e)}")
        except Exception as e:  # never leave a task "running"
            log.exception("task crashed", extra={"task": self.task.id})
            outcome = ("failed", f"internal error: {type(e).__name__}: {e}")
        finally:
            self.task.meshes.clear()  # the files of a task that ended before its frames: not kept with its record
            if self.loop is not None:
                self.loop.stop()
                st = self.loop.stats
                jitter = st.jitter_ms(self.loop.period)
                self.task.event("loop", commands=st.cycles, refused=st.refused, holds=st.holds,
                                command_rate_hz=round(st.command_rate_hz, 1),
                                jitter_p99_ms=round(float(np.percentile(jitter, 99)), 3) if len(jitter) else None,
                                estop_ms=st.estop_ms, watchdog_hold_ms=st.watchdog_hold_ms,
                                safety=dict(self.loop.safety.counts), scheduling=self.loop.realtime,
                                timing=st.timing())
            if driver is not None:
                driver.close()
            self.close()
            self._set(*outcome)  # last: whoever sees the end sees every event before it
            if self.on_end is not None:
                try:
                    self.on_end(self.task)
                except Exception:
                    log.exception("a finished task's record was not kept", extra={"task": self.task.id})

    def _limits(self) -> Limits:
        s = self.s
        box = (s.franka_workspace_min, s.franka_workspace_max) if self.task.driver == "franka" else \
            (s.workspace_min, s.workspace_max)
        return Limits(*box, s.max_velocity, s.max_acceleration, s.max_rotational_velocity,
                      s.max_rotational_acceleration)

    def _items(self) -> list[SceneItem]:
        return [SceneItem(o["name"], o["category"], o["mesh_key"]) for o in self.task.scene]

    def preflight(self) -> None:
        """Before the task is accepted: its plan (an instruction the decomposer refuses fails here, not later), and
        for a real robot every frame the plan needs, so that a task whose object lacks the part a step needs is
        refused at once (PartMissing), not found out mid-task."""
        if self.task.driver != "franka":  # the sim's scene is made from the plan, its objects named by category
            self.task.plan = self._decompose(None)
            return
        items = {o.name: o for o in self._items()}
        self.task.plan = self._decompose(list(items))
        for step in self.task.plan.steps:
            if step.object in items:
                self.frame(items[step.object], step.action, "passive")
            if step.actor in items:
                self.frame(items[step.actor], step.action, "active")

    def close(self) -> None:
        """Release the service connections of a runner that will not run."""
        self.policy_channel.close()
        self.http.close()

    def _http(self, service: str, base: str, method: str, path: str, **kw: Any) -> httpx.Response:
        """A call to another HTTP service; ServiceUnreachable, naming it, where it does not answer."""
        try:
            return self.http.request(method, base + path, **kw)
        except httpx.HTTPError as e:
            raise ServiceUnreachable(f"the {service} at {base} could not be reached: {type(e).__name__}: "
                                     f"{str(e)[:160]}") from None

    def _decompose(self, scene: list[str] | None) -> Plan:
        r = self._http("decomposer", self.s.decomposer_url, "POST", "/decompose",
                       json={"instruction": self.task.instruction, "scene_objects": scene})
        if r.status_code != 200:
            raise TaskFailed(f"the decomposer refused the instruction: {r.json().get('detail', r.text)}")
        return Plan.model_validate(r.json())
    def _real_scene(self, items: list[SceneItem], poses: dict[str, np.ndarray]) -> RegisteredScene:
        """The real objects as registered in the request, or, with a camera (FUNCANON_FRANKA_CAMERA), tracked from
        there by their meshes."""
        if self.s.franka_camera == "none":
            return RegisteredScene(poses)
        if not self.s.franka_camera_pose:
            raise TaskFailed("the camera's pose in the robot's base frame is not set: FUNCANON_FRANKA_CAMERA_POSE")
        meshes = {o.name: self._body_mesh(o) for o in items}
        try:
            camera = RealSenseCamera(load_camera_pose(self.s.franka_camera_pose), self.s.franka_camera_serial)
        except (RuntimeError, ValueError) as e:
            raise TaskFailed(f"the camera could not be started: {e}") from None
        try:
            return TrackedScene(poses, meshes, camera, floor_z=self.s.franka_table_z)
        except Exception:
            camera.close()
            raise

    def _body_mesh(self, obj: SceneItem) -> trimesh.Trimesh:
        """The object's mesh in its file's coordinates (the frame its pose is given in): uploaded with the task, or
        stored by the aligner under its key."""
        upload = self.task.meshes.get(obj.mesh_key)
        if upload is None:
            r = self._http("aligner", self.s.aligner_url, "GET", f"/meshes/{obj.mesh_key}")
            if r.status_code != 200:
                raise TaskFailed(f"the aligner has no mesh of the {obj.name} to track it by: "
                                 f"{r.json().get('detail', r.text)}")
            upload = r.content, r.headers.get("x-mesh-format", "")
        try:
            return load_mesh(upload[0], upload[1]).in_input()
        except MeshError as e:
            raise TaskFailed(f"the mesh of the {obj.name} does not load: {e}") from None


    def frame(self, obj: SceneItem, verb: str, role: str) -> tuple[np.ndarray, bool]:
        """The object's functional frame in its body frame, and whether the frame is symmetric (its yaw free);
        PartMissing where the aligner found no part that serves."""
        if (obj.mesh_key, verb, role) in self.frames:
            return self.frames[(obj.mesh_key, verb, role)]
        form = {"action": verb, "role": role, "category": obj.category}
        upload = self.task.meshes.pop(obj.mesh_key, None)  # the aligner stores it, for the policy's workers too
        if upload is None:
            r = self._http("aligner", self.s.aligner_url, "POST", "/align", data={**form, "mesh_key": obj.mesh_key})
        else:
            r = self._http("aligner", self.s.aligner_url, "POST", "/align", data=form,
                               files={"file": (f"{obj.name}.{upload[1]}", upload[0])})
        if r.status_code != 200:
            raise TaskFailed(f"the aligner could not align the {obj.category}: {r.json().get('detail', r.text)}")
        body = r.json()
        if not body.get("found", True):
            rejected = [g["reason"] for g in body.get("regions", []) if g.get("reason") and "candidate" in g["reason"]]
            raise PartMissing(f"the aligner found no part of the {obj.name} ({obj.category}) that serves ({verb}, "
                              f"{role})" + (f": {rejected[0]}" if rejected else ""))
        f = body["frame"]
        out = matrix(np.array(f["position"]), np.array(f["quat_xyzw"])), bool(body["symmetric"])
        self.frames[(obj.mesh_key, verb, role)] = out
        return out

    def _check(self) -> None:
        if self.task.cancel.is_set():
            raise TaskFailed("cancelled")
        if self.estopped.is_set():
            raise TaskFailed("e-stop engaged")
