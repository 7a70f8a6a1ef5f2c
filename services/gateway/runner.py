"""One task on the gateway: the decomposer's plan, the aligner's frames for each step, action chunks streamed from
the policy service, and the paced control loop that drives the robot under the safety layer. Every way it ends
(success, a failed check, a service error, cancel, e-stop) leaves the task in a terminal state with a reason."""

from __future__ import annotations

import logging
import queue
import threading
import time
import uuid
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import grpc
import httpx
import numpy as np
import trimesh

from funcanon.objects import MeshError, load_mesh
from funcanon.policy.chunking import ChunkFollower
from funcanon.robot.camera import RealSenseCamera, load_camera_pose
from funcanon.robot.control import (
    ControlLoop,
    StepObserver,
    StreamClosed,
    back_off_path,
    chunk_start,
    chunk_targets,
    close_on_arrival,
    interpolate,
)
from funcanon.robot.filtering import PoseFilter
from funcanon.robot.franka import FrankaDriver
from funcanon.robot.safety import Limits, SafetyLayer
from funcanon.robot.scene import RegisteredScene, TrackedScene
from funcanon.schemas import GRIPPER, RELEASE_AFTER
from funcanon.sim.tasks import scene_categories
from funcanon.transfer import free_yaw, matrix
from services.common.grpc_setup import KEEPALIVE
from services.gateway.drivers import FrankaTaskDriver, SceneItem, SimDriver
from services.gateway.settings import GatewaySettings
from services.gen.funcanon.v1 import policy_pb2, policy_pb2_grpc

log = logging.getLogger("funcanon.gateway")
TASK_OF_VERB = {"pour": "pour", "water": "water", "place": "put_in", "insert": "put_in"}  # the sim task a plan needs
TERMINAL = ("succeeded", "completed", "failed", "cancelled")  # completed: ran to its end, no sensor checked it
POLICY_HZ = 10.0  # the rate of a chunk's poses
SETTLE_STILL = 6  # observations 20 ms apart within 1 mm of each other: the hand has stopped (see Runner._settle)


def chunk_seed(policy_seed: int, step: int, attempt: int, k: int) -> int:
    """The policy's noise seed for chunk `k` of an attempt at plan step `step`: its own for every chunk of every task
    (the same seed for every task's k-th chunk would draw one sample of the policy's noise over and over, and a
    grasp run again would repeat its miss), and the same again for a task given the same `policy_seed`."""
    return int(np.random.SeedSequence([policy_seed, step, attempt, k]).generate_state(1, np.uint64)[0] >> 1)


class TaskFailed(RuntimeError):
    """A step could not go on; the message is the task's failure reason."""


class GraspMissed(TaskFailed):
    """A grasp that did not hold (the driver's word: the sim's physics, a real gripper's fingers that met): the
    step may back off and run again (`grasp_attempts`)."""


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
    plan: list[dict[str, Any]] = field(default_factory=list)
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
                "policy_seed": self.policy_seed, "status": self.status,
                "step": self.step, "failure": self.failure, "plan": self.plan,
                "subtask_success": self.subtask_success, "events": self.events}


class Runner:
    """Runs one task in its own thread. `loop` is the task's control loop while it runs (the e-stop reaches it)."""

    def __init__(self, task: Task, settings: GatewaySettings, estopped: threading.Event) -> None:
        self.task, self.s, self.estopped = task, settings, estopped
        self.loop: ControlLoop | None = None
        self.info = policy_pb2.PolicyInfo()  # the served checkpoint's configuration, asked for when the task starts
        self.http = httpx.Client(timeout=60)
        self.policy_channel = grpc.insecure_channel(settings.policy_target, options=KEEPALIVE)
        self.policy = policy_pb2_grpc.PolicyServiceStub(self.policy_channel)

    def start(self) -> threading.Thread:
        thread = threading.Thread(target=self.run, name=f"task-{self.task.id}", daemon=True)
        thread.start()
        return thread

    def _set(self, status: str, failure: str | None = None) -> None:
        self.task.status, self.task.failure = status, failure
        self.task.event("status", status=status, failure=failure)

    def _driver(self) -> SimDriver | FrankaTaskDriver:
        """The task's robot and scene: a sim session with the scene the instruction names, or the real arm."""
        if self.task.driver == "franka":
            items = [SceneItem(o["name"], o["category"], o["mesh_key"]) for o in self.task.scene]
            objects = self._real_scene(items, {o["name"]: matrix(np.array(o["pose"]["position"]),
                                                                 np.array(o["pose"]["quat_xyzw"]))
                                               for o in self.task.scene})
            try:
                arm = FrankaDriver(self.s.franka_host, self.s.franka_realtime_ignore, self.s.franka_dynamics_factor)
            except Exception as e:  # franky's network and control errors have no common base
                objects.close()
                raise TaskFailed(f"could not connect to the Franka at {self.s.franka_host}: {e}") from None
            return FrankaTaskDriver(arm, items, objects)
        plan = self._decompose(None)
        task_name = self.task.sim.get("task") or TASK_OF_VERB.get(plan[-1]["action"])
        if task_name is None:
            raise TaskFailed(f"the sim has no task for the verb '{plan[-1]['action']}'")
        return SimDriver(self.s.sim_target, task_name, self.task.sim.get("level", "pose"),
                         int(self.task.sim.get("seed", 0)), self.s.rate_hz, scene_categories(task_name, plan))

    def run(self) -> None:
        driver: SimDriver | FrankaTaskDriver | None = None
        outcome: tuple[str, str | None] = ("failed", "internal error: the task ended without an outcome")
        try:
            self._set("running")
            driver = self._driver()
            self.info = self.policy.Info(policy_pb2.InfoRequest(), timeout=self.s.chunk_timeout_s)
            scene = {o.name: o for o in driver.scene}
            # the sim names its objects by category; a real scene's names are the user's
            words = [o.category for o in driver.scene] if isinstance(driver, SimDriver) else list(scene)
            self.task.plan = plan = self._decompose(words)
            self.task.event("plan", steps=plan, scene={n: o.category for n, o in scene.items()})
            self.loop = ControlLoop(driver, SafetyLayer(self._limits()), self.s.rate_hz, self.s.watchdog_ms,
                                    self.s.loop_priority)
            self.loop.start()
            grasp: np.ndarray | None = None
            for step in plan:
                self.task.step = step["step"]
                self.task.event("step", **step)
                grasp = self._attempt(step, driver, scene, grasp)
            self._hold_gripper(self.loop.last_command_closed(), 1.0)  # let the liquid or the object settle
            self.task.subtask_success, why = driver.success()
            ok = bool(self.task.subtask_success and self.task.subtask_success[-1])
            if not driver.checks_success:
                outcome = ("completed", None)
                self.task.event("unchecked", reason=why)
            elif ok:
                outcome = ("succeeded", None)
            else:
                outcome = ("failed", f"the task's success check failed in the sim: {why}")
        except (TaskFailed, StreamClosed) as e:
            outcome = ("cancelled" if self.task.cancel.is_set() else "failed", str(e))
        except grpc.RpcError as e:
            outcome = ("failed", f"a service call failed: {e.code().name}: {e.details()}")
        except httpx.HTTPError as e:
            outcome = ("failed", f"a service call failed: {type(e).__name__}: {e}")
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
            self.policy_channel.close()
            self.http.close()
            self._set(*outcome)  # last: whoever sees the end sees every event before it

    def _limits(self) -> Limits:
        s = self.s
        box = (s.franka_workspace_min, s.franka_workspace_max) if self.task.driver == "franka" else \
            (s.workspace_min, s.workspace_max)
        return Limits(*box, s.max_velocity, s.max_acceleration, s.max_rotational_velocity,
                      s.max_rotational_acceleration)

    def _decompose(self, scene: list[str] | None) -> list[dict[str, Any]]:
        r = self.http.post(f"{self.s.decomposer_url}/decompose",
                           json={"instruction": self.task.instruction, "scene_objects": scene})
        if r.status_code != 200:
            raise TaskFailed(f"the decomposer refused the instruction: {r.json().get('detail', r.text)}")
        return list(r.json()["steps"])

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
            r = self.http.get(f"{self.s.aligner_url}/meshes/{obj.mesh_key}")
            if r.status_code != 200:
                raise TaskFailed(f"the aligner has no mesh of the {obj.name} to track it by: "
                                 f"{r.json().get('detail', r.text)}")
            upload = r.content, r.headers.get("x-mesh-format", "")
        try:
            return load_mesh(upload[0], upload[1]).in_input()
        except MeshError as e:
            raise TaskFailed(f"the mesh of the {obj.name} does not load: {e}") from None

    def _frame(self, obj: SceneItem, verb: str, role: str) -> tuple[np.ndarray, bool]:
        """The object's functional frame in its body frame, and whether the frame is symmetric (its yaw free)."""
        form = {"action": verb, "role": role, "category": obj.category}
        upload = self.task.meshes.pop(obj.mesh_key, None)  # the aligner stores it, for the policy's workers too
        if upload is None:
            r = self.http.post(f"{self.s.aligner_url}/align", data={**form, "mesh_key": obj.mesh_key})
        else:
            r = self.http.post(f"{self.s.aligner_url}/align", data=form,
                               files={"file": (f"{obj.name}.{upload[1]}", upload[0])})
        if r.status_code != 200:
            raise TaskFailed(f"the aligner could not align the {obj.category}: {r.json().get('detail', r.text)}")
        f = r.json()["frame"]
        return matrix(np.array(f["position"]), np.array(f["quat_xyzw"])), bool(r.json()["symmetric"])

    def _check(self) -> None:
        if self.task.cancel.is_set():
            raise TaskFailed("cancelled")
        if self.estopped.is_set():
            raise TaskFailed("e-stop engaged")

    def _wait_idle(self, until_left_s: float = 0.0) -> None:
        """Until the loop has at most `until_left_s` of commands queued."""
        assert self.loop is not None
        while len(self.loop.queue) > until_left_s * self.s.rate_hz:
            self._check()
            if self.loop.closed_reason is not None:
                raise StreamClosed(self.loop.closed_reason)
            time.sleep(0.002)

    def _settle(self, driver: SimDriver | FrankaTaskDriver) -> float:
        """Wait (at most `settle_s`) for the hand to come within `settle_mm` of where the loop takes it, or to stop
        short of it (a finger against the handle), the loop holding it: the gripper changes where the step ends,
        not where a trailing arm is. Returns the seconds waited."""
        assert self.loop is not None
        t0 = time.monotonic()
        target = self.loop.heading_for()[:3, 3]
        seen: deque[np.ndarray] = deque(maxlen=SETTLE_STILL)
        while time.monotonic() - t0 < self.s.settle_s:
            self._check()
            seen.append(driver.pose()[0])  # the hand alone: a camera's tracking of the objects takes 0.1 s
            if np.linalg.norm(seen[-1] - target) <= self.s.settle_mm / 1000:
                break
            if len(seen) == SETTLE_STILL and np.linalg.norm(seen[-1] - seen[0]) < 0.001:
                break  # still for 0.1 s: blocked where it is
            time.sleep(0.02)
        return round(time.monotonic() - t0, 2)

    def _hold_gripper(self, closed: bool, seconds: float) -> None:
        assert self.loop is not None
        last = self.loop.last_sent()
        self.loop.push(interpolate(last, np.repeat(last[None], max(1, int(seconds * POLICY_HZ)), axis=0),
                                   [closed] * max(1, int(seconds * POLICY_HZ)), int(self.s.rate_hz / POLICY_HZ)))
        self._wait_idle()
        self.loop.end_stream()

    def _observer(self, driver: SimDriver | FrankaTaskDriver, obj: str, o_frame: np.ndarray, o_symmetric: bool,
                  actor: str | None, a_frame: np.ndarray | None) -> StepObserver:
        """A step's observations from the driver's poses (the actor None: the gripper's TCP), each object's smoothed
        by its `PoseFilter` as the executor's are, the object's frame read as the served checkpoint learnt it
        (PolicyConfig.symmetric_yaw), as many as it takes (obs_horizon)."""
        filters = {name: PoseFilter() for name in (obj, actor) if name is not None}

        def bodies() -> tuple[np.ndarray, np.ndarray]:
            state = driver.observe()

            def read(name: str) -> np.ndarray:
                return filters[name](state.objects[name], state.ee if state.held == name else None)
            return read(obj), state.ee if actor is None else read(actor)

        return StepObserver(bodies, o_frame, a_frame, self.info.obs_horizon,
                            free_yaw(self.info.symmetric_yaw, o_symmetric))

    def _attempt(self, step: dict[str, Any], driver: SimDriver | FrankaTaskDriver, scene: dict[str, SceneItem],
                 grasp: np.ndarray | None) -> np.ndarray | None:
        """One plan step (`_step`); a grasp that did not hold (`GraspMissed`) backs off to where the step began and
        runs again, at most `grasp_attempts` times in all, within the step's one time limit."""
        begin, started, attempt = matrix(*driver.pose()), driver.clock(), 1  # the hand alone: no camera's tracking
        while True:
            try:
                return self._step(step, driver, scene, grasp, started, attempt)
            except GraspMissed as e:
                if attempt >= self.s.grasp_attempts:
                    raise
                self.task.event("regrasp", step=step["step"], attempt=attempt, reason=str(e))
                self._back_off(begin)
                attempt += 1

    def _back_off(self, begin: np.ndarray) -> None:
        """Open, and take the hand along `back_off_path` to `begin` at `back_off_speed`, through the safety layer."""
        assert self.loop is not None
        self._hold_gripper(False, 0.3)
        last, commands = self.loop.last_sent(), []
        for waypoint in back_off_path(last, begin):
            span = float(np.linalg.norm(waypoint[:3, 3] - last[:3, 3])) / self.s.back_off_speed
            commands += interpolate(last, waypoint[None], [False], max(1, int(np.ceil(span * self.s.rate_hz))))
            last = waypoint
        self.loop.push(commands)
        self._wait_idle()
        self.loop.end_stream()

    def _step(self, step: dict[str, Any], driver: SimDriver | FrankaTaskDriver, scene: dict[str, SceneItem],
              grasp: np.ndarray | None, started: float | None = None, attempt: int = 1) -> np.ndarray | None:
        """One plan step closed loop; returns the grasp transform (measured when a grasp closes). `started`: when
        the step's time limit began (the robot's clock; now, unless an earlier attempt of it ran); `attempt`: which
        attempt at the step this is (its chunks' noise is its own)."""
        assert self.loop is not None
        verb, actor_name, obj_name = step["action"], step["actor"], step["object"]
        if obj_name not in scene or (actor_name != GRIPPER and actor_name not in scene):
            raise TaskFailed(f"step {step['step']}: the plan names an object the scene does not have")
        obj = scene[obj_name]
        actor = None if actor_name == GRIPPER else scene[actor_name]
        o_frame, o_symmetric = self._frame(obj, verb, "passive")
        a_frame = None if actor is None else self._frame(actor, verb, "active")[0]
        if actor is not None and grasp is None:
            raise TaskFailed(f"step {step['step']}: the {actor.category} is not held")
        requests: queue.Queue[policy_pb2.PolicyObservation | None] = queue.Queue()
        chunks: queue.Queue[policy_pb2.ActionChunk | Exception] = queue.Queue()

        def outgoing() -> Iterator[policy_pb2.PolicyObservation]:
            while (item := requests.get()) is not None:
                yield item

        def read(stream: Any) -> None:
            try:
                for c in stream:
                    chunks.put(c)
            except grpc.RpcError as e:
                chunks.put(e)

        # the stream's deadline is wall time and the step's limit the robot's, which a slow sim keeps behind the
        # wall's: the limit + 30 s cut a pour off at 40 Hz, so it allows a sim down to a tenth of real time (each
        # chunk has its own timeout besides)
        stream = self.policy.StreamActions(outgoing(), timeout=10 * self.s.step_limit_s + 30)
        threading.Thread(target=read, args=(stream,), daemon=True).start()
        observe = self._observer(driver, obj_name, o_frame, o_symmetric, None if actor is None else actor_name, a_frame)
        t0, k = time.monotonic(), 0
        started = driver.clock() if started is None else started
        hand_from = driver.observe().ee[:3, 3]
        follower = ChunkFollower(self.info.n_action_steps)
        latencies: list[float] = []
        o_world = observe.object_world
        try:
            while not follower.done:
                self._check()
                if driver.clock() - started > self.s.step_limit_s:  # the robot's time: a slow sim gets its 20 s
                    raise TaskFailed(f"step {step['step']} ({verb}) ran past its {self.s.step_limit_s:g} s limit")
                asked, queued = time.monotonic(), len(self.loop.queue)  # the commands left of the plan now
                requests.put(policy_pb2.PolicyObservation(
                    relative_pose=observe.poses().ravel().tolist(), verb=verb, object_mesh_key=obj.mesh_key,
                    actor_mesh_key="" if actor is None else actor.mesh_key, object_category=obj.category,
                    actor_category="" if actor is None else actor.category, timestamp=time.time(), step_index=k,
                    seed=chunk_seed(self.task.policy_seed, step["step"], attempt, k)))
                try:
                    chunk = chunks.get(timeout=self.s.chunk_timeout_s)
                except queue.Empty:
                    raise TaskFailed(f"the policy sent no chunk within {self.s.chunk_timeout_s:.0f} s") from None
                if isinstance(chunk, Exception):
                    raise chunk
                latencies.append((time.monotonic() - asked) * 1000)
                try:
                    self.loop.keep_alive()
                except StreamClosed as e:
                    raise StreamClosed(f"{e} (the policy's chunk took {latencies[-1]:.0f} ms)") from None
                part = follower.next(np.c_[np.asarray(chunk.poses).reshape(-1, 9), chunk.gripper, chunk.progress])
                # behind the part, the rest of the plan it follows: carried out only while the next chunk is late
                ahead = part[:0] if follower.done else follower.ahead()
                targets = chunk_targets(o_world, np.r_[part, ahead][:, :9], a_frame, grasp)
                # the robot's time since the observation: the commands carried out meanwhile (none where it held
                # still, as before a step's first chunk), and the chunk carried out chunk_ahead_s ahead of that
                moved = max(0, queued - len(self.loop.queue)) / self.s.rate_hz + self.s.chunk_ahead_s
                skip, first = chunk_start(moved, len(part), POLICY_HZ, self.s.rate_hz)
                # a new part replaces the rest of the last, so a grasp's close comes where its step ends; the poses
                # ahead keep the gripper as the part leaves it
                closed = close_on_arrival(part[:, 9] > 0.5, self.loop.last_command_closed())
                closed = np.r_[closed, np.repeat(closed[-1], len(ahead))]
                substeps = int(self.s.rate_hz / POLICY_HZ)
                self.loop.push(interpolate(self.loop.last_sent(), targets[skip:], closed[skip:], substeps, first))
                if not follower.done:  # observed twice, one pose apart, as the policy learnt (10 Hz)
                    spare = len(ahead) * substeps / self.s.rate_hz
                    self._wait_idle(spare + self.s.lead_s + 1.0 / POLICY_HZ)
                    observe()
                    self._wait_idle(spare + self.s.lead_s)
                    observe()
                    o_world = observe.object_world
                k += 1
            self._wait_idle(0.0)
        except BaseException:
            stream.cancel()  # the step failed: nothing more is wanted from the stream, however far the server is
            raise
        finally:
            requests.put(None)
        self.loop.end_stream()
        settled = self._settle(driver) if verb == "grasp" or verb in RELEASE_AFTER else None
        self.task.event("step_done", step=step["step"], chunks=k, leaps=follower.leaps,
                        seconds=round(time.monotonic() - t0, 2), robot_seconds=round(driver.clock() - started, 2),
                        chunk_ms_p50=round(float(np.median(latencies)), 1),
                        chunk_ms_max=round(max(latencies), 1), hand_from=np.round(hand_from, 3).tolist(),
                        hand_to=np.round(driver.observe().ee[:3, 3], 3).tolist(),  # m, in the driver's frame
                        target_to=np.round(self.loop.heading_for()[:3, 3], 3).tolist(), settle_s=settled)
        if verb == "grasp":  # a grasp ends closed, as a place ends open
            self._hold_gripper(True, 0.4)
            state = driver.observe_grasp(obj_name)
            if state.held != obj_name:
                raise GraspMissed(f"step {step['step']}: the grasp of the {obj.category} did not hold")
            return np.asarray(np.linalg.inv(state.objects[obj_name]) @ state.ee)
        if verb in RELEASE_AFTER:
            self._hold_gripper(False, 0.3)
        return grasp
