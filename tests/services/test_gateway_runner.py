"""The gateway's task runner feeds the policy as the served checkpoint learnt: a symmetric frame read at world
heading 0 for a checkpoint of data format 6 or later (`Info.symmetric_yaw` "world"), at the body's yaw before. A
real arm's scene: registered, or tracked by a camera, whose every missing piece fails the task with its reason. A
step's time limit runs on the robot's clock, and a late chunk finds the arm carrying on along the last one."""

from __future__ import annotations

import hashlib
import io
import json
import os
import threading
import time
import uuid
from abc import ABC, abstractmethod
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from funcanon.geometry import free_yaw, matrix
from funcanon.objects import make_object
from funcanon.robot.control import ControlLoop
from funcanon.robot.safety import Limits, SafetyLayer
from funcanon.robot.scene import RegisteredScene
from funcanon.rollout.paced import PacedBody, RobotState
from funcanon.rollout.steps import RolloutFailed, StepFrames, StepRecord, run_step
from funcanon.schemas import AVOStep
from services.aligner.app import create_app
from services.aligner.settings import AlignerSettings
from services.common.cache import ByteStore
from services.gateway.drivers import SceneItem
from services.gateway.runner import ServicePolicy, Task, TaskFailed, TaskRunner
from services.gateway.settings import GatewaySettings
from services.gen.funcanon.v1 import policy_pb2
from tests.servers import serve

TCP = matrix(np.array([0.1, 0.2, 0.3]), np.array([1.0, 0.0, 0.0, 0.0]))


class TurnedCup:
    """A driver whose cup stands at one place, turned by `yaw` about its axis; the hand stays where it is."""

    def __init__(self, yaw: float) -> None:
        self.cup = matrix(np.array([0.05, -0.1, 0.0]), Rotation.from_euler("z", yaw).as_quat())

    def observe(self) -> RobotState:
        return RobotState(TCP, {"cup": self.cup}, None)

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        return TCP[:3, 3], Rotation.from_matrix(TCP[:3, :3]).as_quat()


def _poses(symmetric_yaw: str, yaw: float, symmetric: bool = True) -> np.ndarray:
    o_frame = matrix(np.array([0.0, 0.0, 0.05]), np.array([0.0, 0.0, 0.0, 1.0]))
    body = PacedBody(TurnedCup(yaw), None, None)  # type: ignore[arg-type]
    return body.observer("cup", None, StepFrames(o_frame, symmetric, None), 3,
                         free_yaw(symmetric_yaw, symmetric)).poses()


def test_a_world_checkpoint_sees_the_same_poses_however_the_cup_is_turned() -> None:
    a, b = _poses("world", 0.0), _poses("world", 2.0)
    assert a.shape == (3, 9) and np.allclose(a, b, atol=1e-9)


def test_a_body_checkpoint_and_an_asymmetric_frame_read_the_bodys_yaw() -> None:
    assert not np.allclose(_poses("body", 0.0), _poses("body", 2.0), atol=1e-3)
    assert not np.allclose(_poses("world", 0.0, symmetric=False), _poses("world", 2.0, symmetric=False), atol=1e-3)


@contextmanager
def runner(task: Task, **settings: Any) -> Iterator[TaskRunner]:
    r = TaskRunner(task, GatewaySettings(**settings), threading.Event())
    try:
        yield r
    finally:
        r.policy_channel.close()
        r.http.close()


def kettle_file() -> bytes:
    buf = io.BytesIO()
    make_object("kettle", 4).mesh.export(buf, file_type="obj")
    return buf.getvalue()


KETTLE = kettle_file()
KEY = hashlib.sha256(KETTLE).hexdigest()
ITEMS = [SceneItem("kettle", "kettle", KEY)]
POSES = {"kettle": matrix(np.array([0.5, 0.0, 0.1]), np.array([0, 0, 0, 1.0]))}


def test_without_a_camera_the_real_scene_is_as_registered() -> None:
    with runner(Task("grasp the kettle", "franka", {})) as r:
        scene = r._real_scene(ITEMS, POSES)
    assert type(scene) is RegisteredScene and np.allclose(scene.pose("kettle", np.eye(4)), POSES["kettle"])


def test_a_camera_without_its_calibration_fails_the_task_saying_which_setting() -> None:
    with runner(Task("grasp the kettle", "franka", {}), franka_camera="realsense") as r, \
            pytest.raises(TaskFailed, match="FUNCANON_FRANKA_CAMERA_POSE"):
        r._real_scene(ITEMS, POSES)


def test_a_camera_that_cannot_start_fails_the_task_with_the_reason(tmp_path: Path) -> None:
    pose = tmp_path / "camera.json"
    pose.write_text(json.dumps({"position": [1.2, 0.0, 0.8], "quat_xyzw": [0, 0, 0, 1]}))
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    task = Task("grasp the kettle", "franka", {}, meshes={KEY: (KETTLE, "obj")})  # the mesh uploaded with the task
    with runner(task, franka_camera="realsense", franka_camera_pose=str(bad)) as r, \
            pytest.raises(TaskFailed, match=r"camera could not be started: .*needs position"):
        r._real_scene(ITEMS, POSES)
    with runner(task, franka_camera="realsense", franka_camera_pose=str(pose)) as r, \
            pytest.raises(TaskFailed, match=r"camera could not be started: no RealSense .*No device connected"):
        r._real_scene(ITEMS, POSES)  # this machine has none


def test_a_tracked_object_s_mesh_comes_from_the_aligner_by_key(tmp_path: Path) -> None:
    store = ByteStore(os.environ.get("REDIS_URL", "redis://127.0.0.1:6379/0"),
                      prefix=f"funcanon-test-{uuid.uuid4().hex[:8]}")
    assert store.ping(), "the tests need Redis (make test starts one)"
    with serve(create_app(AlignerSettings(), store)) as aligner, \
            runner(Task("grasp the kettle", "franka", {}), aligner_url=aligner) as r:
        with pytest.raises(TaskFailed, match="aligner has no mesh of the kettle"):
            r._body_mesh(ITEMS[0])
        store.set(f"mesh:{KEY}", KETTLE)
        store.set(f"mesh:{KEY}:format", b"obj")
        mesh = r._body_mesh(ITEMS[0])
    assert np.allclose(mesh.bounds, make_object("kettle", 4).mesh.bounds, atol=1e-6)  # in the file's coordinates


class SlowSim:
    """A sim driver stand-in whose physics runs at a quarter of the wall clock's pace (a machine too slow for the
    control rate); the hand goes where it is sent, beside a cup."""

    checks_success = True

    def __init__(self) -> None:
        self.ticks, self.p, self.q = 0, np.array([0.3, 0.0, 0.3]), np.array([1.0, 0.0, 0.0, 0.0])

    def clock(self) -> float:
        return self.ticks * 0.01 / 4

    def tick(self) -> None:
        self.ticks += 1

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.p, self.q

    def command(self, position: np.ndarray, quat: np.ndarray) -> None:
        self.p, self.q = position, quat

    def hold(self) -> tuple[np.ndarray, np.ndarray]:
        return self.pose()

    def gripper(self, closed: bool) -> None:
        pass

    def observe(self) -> RobotState:
        return RobotState(matrix(self.p, self.q), {"cup": POSES["kettle"]}, None)

    def observe_grasp(self, name: str) -> RobotState:
        return self.observe()


class Stream:
    """A stand-in for a gRPC response stream: the chunks, and `cancel`, which the runner calls when a step fails."""

    def __init__(self, chunks: Iterator[policy_pb2.ActionChunk]) -> None:
        self.chunks, self.cancelled = chunks, False

    def __iter__(self) -> Iterator[policy_pb2.ActionChunk]:
        return self.chunks

    def cancel(self) -> None:
        self.cancelled = True


class StandIn(ABC):
    """A policy service's StreamActions over the chunks a subclass makes; the last stream kept to look at, and the
    noise seed of every request."""

    stream: Stream

    def __init__(self) -> None:
        self.seeds: list[int] = []

    def StreamActions(self, requests: Iterator[policy_pb2.PolicyObservation], timeout: float) -> Stream:
        def kept() -> Iterator[policy_pb2.PolicyObservation]:
            for r in requests:
                self.seeds.append(r.seed)
                yield r
        self.stream = Stream(self.chunks(kept()))
        return self.stream

    @abstractmethod
    def chunks(self, requests: Iterator[policy_pb2.PolicyObservation]) -> Iterator[policy_pb2.ActionChunk]:
        """The chunks it answers the requests with."""


class Unending(StandIn):
    """A policy stream whose every chunk stays where the hand is and never gets on with the step (progress 0)."""

    def chunks(self, requests: Iterator[policy_pb2.PolicyObservation]) -> Iterator[policy_pb2.ActionChunk]:
        for r in requests:
            here = np.asarray(r.relative_pose).reshape(-1, 9)[-1]
            yield policy_pb2.ActionChunk(horizon=16, poses=np.tile(here, 16).tolist(), gripper=[0.0] * 16,
                                         progress=[0.0] * 16)


GRASP_CUP = AVOStep(step=1, action="grasp", actor="robot gripper", object="cup")


def wire(r: TaskRunner, policy: StandIn, driver: Any, watchdog_ms: float = 1000.0,
         limits: Limits | None = None) -> None:
    """What a step needs of the runner without the services: a served checkpoint's Info, the policy's stand-in, a
    functional frame at each body's origin, and a control loop on `driver`, started."""
    r.info = policy_pb2.PolicyInfo(obs_horizon=2, horizon=16, n_action_steps=8, symmetric_yaw="world")
    r.policy = policy  # type: ignore[assignment]
    r.frame = lambda obj, verb, role: (np.eye(4), False)  # type: ignore[method-assign]
    r.loop = ControlLoop(driver, SafetyLayer(limits), 100.0, watchdog_ms).start()


def step(r: TaskRunner, driver: Any) -> StepRecord:
    """The grasp of the cup run by the step machine as the runner runs it: on the paced body, over the policy's
    stand-in; the record of how it went (also when it fails)."""
    assert r.loop is not None
    record = StepRecord(1, "grasp", "robot gripper", "cup")
    body = PacedBody(driver, r.loop, r._pacing(), r._check)
    policy = ServicePolicy(r, {"cup": SceneItem("cup", "cup", KEY)})
    run_step(GRASP_CUP, body, policy, r._settings(), None, record, r._emit)
    return record

def test_a_step_s_time_limit_runs_on_the_robot_s_clock_not_the_wall_s() -> None:
    """A sim slower than real time gets its whole limit of sim time: the step fails no sooner than 4 times the
    limit of wall time at a quarter of the pace, and says which limit it ran past."""
    driver = SlowSim()
    with runner(Task("pick up the cup", "sim", {}), step_limit_s=0.5) as r:
        wire(r, Unending(), driver)
        t0 = time.monotonic()
        try:
            with pytest.raises(RolloutFailed, match=r"step 1 \(grasp\) ran past its 0.5 s limit"):
                step(r, driver)
        finally:
            r.loop.stop()
        assert time.monotonic() - t0 >= 2.0 and driver.clock() >= 0.5
        assert r.policy.stream.cancelled  # a failed step cancels its stream


class Late(StandIn):
    """A policy stream whose chunks after the first come `delay_s` late and move the hand 1 cm a pose along y;
    their progress runs on from chunk to chunk, and the third's part ends the step."""

    def __init__(self, delay_s: float) -> None:
        super().__init__()
        self.delay_s = delay_s

    def chunks(self, requests: Iterator[policy_pb2.PolicyObservation]) -> Iterator[policy_pb2.ActionChunk]:
        for n, r in enumerate(requests):
            if n:
                time.sleep(self.delay_s)
            poses = np.tile(np.asarray(r.relative_pose).reshape(-1, 9)[-1], (16, 1))
            poses[:, 1] += 0.01 * np.arange(1, 17)
            yield policy_pb2.ActionChunk(horizon=16, poses=poses.ravel().tolist(), gripper=[0.0] * 16,
                                         progress=np.minimum(1.0, 0.4 * n + 0.05 * np.arange(16)).tolist())


def test_a_chunk_later_than_the_lead_and_the_watchdog_is_bridged_by_the_rest_of_the_last_chunk() -> None:
    """The poses the last chunk held beyond its part are queued behind it: a chunk 0.5 s late, against a lead of
    0.1 s and a watchdog of 0.1 s, finds the hand still moving along them (without them the watchdog closed the
    stream); the step ends on its progress, the hand moved on, and nothing past the last part was carried out."""
    driver = SlowSim()
    with runner(Task("pick up the cup", "sim", {}), lead_s=0.1, watchdog_ms=100.0, settle_s=0.1) as r:
        wire(r, Late(0.5), driver, watchdog_ms=100.0)
        y0 = driver.p[1]
        try:
            with pytest.raises(RolloutFailed, match="the grasp of the cup did not hold"):  # the step ran to its end
                step(r, driver)
        finally:
            r.loop.stop()
        assert r.loop.closed_reason is None and not r.policy.stream.cancelled  # the stream ended with the step
        done = next(e for e in r.task.events if e["event"] == "step_done")
        assert done["chunks"] == 3 and done["chunk_ms_p50"] >= 500
        # three parts of 8 cm, each from where the last chunk was observed: at least two parts' worth, no more
        # than the three parts and one chunk's poses ahead
        assert 0.16 <= driver.p[1] - y0 <= 0.32 + 0.08, driver.p


class Recording(SlowSim):
    """SlowSim, keeping every position it was sent."""

    def __init__(self) -> None:
        super().__init__()
        self.sent: list[np.ndarray] = []

    def command(self, position: np.ndarray, quat: np.ndarray) -> None:
        super().command(position, quat)
        self.sent.append(np.array(position))


class SlowFirst(Late):
    """Late's chunks, the first of them `delay_s` late and the others in time."""

    def chunks(self, requests: Iterator[policy_pb2.PolicyObservation]) -> Iterator[policy_pb2.ActionChunk]:
        delay, self.delay_s = self.delay_s, 0.0
        time.sleep(delay)
        yield from super().chunks(requests)


@pytest.mark.parametrize(("ahead_s", "first_step_m"), [(0.0, 0.001), (0.1, 0.002)])
def test_a_step_s_first_chunk_is_timed_from_the_robot_holding_still_not_from_its_latency(
        ahead_s: float, first_step_m: float) -> None:
    """The robot held still while the first chunk took 0.4 s: none of its poses is due yet, so the hand heads for
    its first pose (1 cm away) over one pose's span, or, carried `ahead_s` ahead, for its second; skipped by the
    wall's time it jumped 4 poses on."""
    driver = Recording()
    with runner(Task("pick up the cup", "sim", {}), chunk_ahead_s=ahead_s, settle_s=0.1) as r:
        free = Limits(max_acceleration=1e3, max_rotational_acceleration=1e3)  # the first command as it was sent
        wire(r, SlowFirst(0.4), driver, limits=free)
        y0 = driver.p[1]
        try:
            with pytest.raises(RolloutFailed, match="did not hold"):
                step(r, driver)
        finally:
            r.loop.stop()
    moved = [p[1] - y0 for p in driver.sent if abs(p[1] - y0) > 1e-9]
    assert moved and moved[0] == pytest.approx(first_step_m, abs=1e-6)


class ClosesAtOnce(StandIn):
    """A policy stream whose chunks hold the hand where it is, the gripper closed and the step done: a grasp that
    closes on nothing, wherever the hand is."""

    def chunks(self, requests: Iterator[policy_pb2.PolicyObservation]) -> Iterator[policy_pb2.ActionChunk]:
        for r in requests:
            here = np.asarray(r.relative_pose).reshape(-1, 9)[-1]
            yield policy_pb2.ActionChunk(horizon=16, poses=np.tile(here, 16).tolist(), gripper=[1.0] * 16,
                                         progress=[1.0] * 16)


@pytest.mark.parametrize("attempts", [1, 2])
def test_a_grasp_that_closed_on_nothing_backs_off_to_where_it_began_and_runs_again(attempts: int) -> None:
    """With `grasp_attempts` 2 the missed grasp opens, lifts `LIFT_M`, comes back to where the step began and runs
    once more (a second stream), then fails with the reason; with 1 it fails at once and the hand never lifts."""
    from funcanon.robot.control import LIFT_M

    driver = Recording()
    start = driver.p.copy()
    with runner(Task("pick up the cup", "sim", {}), settle_s=0.1, grasp_attempts=attempts) as r:
        wire(r, ClosesAtOnce(), driver)
        try:
            with pytest.raises(RolloutFailed, match="the grasp of the cup did not hold"):
                step(r, driver)
        finally:
            r.loop.stop()
    kinds = [e["event"] for e in r.task.events]
    assert kinds.count("step_done") == attempts and kinds.count("regrasp") == attempts - 1
    assert len(set(r.policy.seeds)) == len(r.policy.seeds) == attempts  # a grasp run again draws new noise
    highest = max(p[2] for p in driver.sent) - start[2]
    if attempts == 1:
        assert highest < 1e-6
    else:
        assert highest == pytest.approx(LIFT_M, abs=5e-3)
        assert np.allclose(driver.p, start, atol=1e-3)  # the second attempt ran from where the first began


def test_every_chunk_of_a_task_draws_its_own_noise_and_a_task_s_policy_seed_repeats_it() -> None:
    """Each chunk asks for a seed of its own, and two tasks for different ones (the policy's k-th chunk was
    sampled with seed k in every task, so a scene the first draw missed was missed every time); a task given the
    same policy_seed asks for the same seeds again."""
    asked = []
    for policy_seed in (1, 2, 1):
        with runner(Task("pick up the cup", "sim", {}, policy_seed=policy_seed), settle_s=0.1) as r:
            policy, driver = Late(0.0), SlowSim()
            wire(r, policy, driver)
            try:
                with pytest.raises(RolloutFailed, match="did not hold"):
                    step(r, driver)
            finally:
                r.loop.stop()
            asked.append(policy.seeds)
    assert len(asked[0]) == 3 and len(set(asked[0])) == 3
    assert not set(asked[0]) & set(asked[1]) and asked[2] == asked[0]
    assert all(0 <= s < 2**63 for s in asked[0] + asked[1])


def _b64_mesh(category: str, seed: int) -> str:
    import base64

    buf = io.BytesIO()
    make_object(category, seed).mesh.export(buf, file_type="obj")
    return base64.b64encode(buf.getvalue()).decode()


def test_a_real_task_whose_object_lacks_the_part_a_step_needs_is_refused_with_409() -> None:
    """Watering with a cup: the plan is made and every frame asked for before the arm is given the task, and the
    cup's missing spout is the reason of a 409; nothing is queued."""
    from services.decomposer.app import create_app as decomposer_app
    from services.gateway.app import create_app as gateway_app

    store = ByteStore(os.environ.get("REDIS_URL", "redis://127.0.0.1:6379/0"),
                      prefix=f"funcanon-test-{uuid.uuid4().hex[:8]}")
    pose = {"position": [0.5, 0.0, 0.0], "quat_xyzw": [0, 0, 0, 1]}
    scene = [{"name": "cup", "category": "cup", "mesh": _b64_mesh("cup", 1), "mesh_format": "obj", "pose": pose},
             {"name": "plant pot", "category": "plant pot", "mesh": _b64_mesh("plant pot", 1), "mesh_format": "obj",
              "pose": {**pose, "position": [0.5, 0.3, 0.0]}}]
    with serve(decomposer_app()) as decomposer, serve(create_app(AlignerSettings(), store)) as aligner:
        app = gateway_app(GatewaySettings(decomposer_url=decomposer, aligner_url=aligner))
        with serve(app) as gateway:
            r = httpx.post(f"{gateway}/tasks", json={"instruction": "water the plant pot with the cup",
                                                     "driver": "franka", "scene": scene}, timeout=120)
    assert r.status_code == 409, r.text
    assert "found no part of the cup (cup) that serves (water, active)" in r.json()["detail"]
    assert app.state.tasks.tasks == {}


def test_an_instruction_the_decomposer_refuses_is_refused_at_once() -> None:
    """422 with the decomposer's reason on POST /tasks, not 202 and a task that fails later; 503 naming the
    failure where the decomposer cannot be reached. Nothing is queued either way."""
    from services.decomposer.app import create_app as decomposer_app
    from services.gateway.app import create_app as gateway_app
    from tests.servers import free_port

    with serve(decomposer_app()) as decomposer:
        app = gateway_app(GatewaySettings(decomposer_url=decomposer))
        with serve(app) as gateway:
            r = httpx.post(f"{gateway}/tasks", json={"instruction": "sing a song for me"}, timeout=60)
    assert r.status_code == 422 and "no manipulation verb" in r.json()["detail"], r.text
    down = gateway_app(GatewaySettings(decomposer_url=f"http://127.0.0.1:{free_port()}"))
    with serve(down) as gateway:
        r = httpx.post(f"{gateway}/tasks", json={"instruction": "pour water from the kettle into the cup"}, timeout=60)
    assert r.status_code == 503 and "could not be reached" in r.json()["detail"], r.text
    assert app.state.tasks.tasks == {} and down.state.tasks.tasks == {}
