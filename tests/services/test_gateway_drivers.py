"""The gateway's drivers: the sim driver over a real sim service (gRPC on loopback) under the control loop, and
the franka task driver over a stand-in arm (the real one is tested against franky-sim in tests/test_stack.py):
what it holds, where the held object goes, that it claims no success, and, with a depth camera (the sim's),
that it follows an object moved by hand and closes the camera with the arm."""

from __future__ import annotations

import time

import numpy as np
import pytest

from funcanon.geometry import matrix
from funcanon.objects import make_object
from funcanon.perception.depth import pose_error
from funcanon.robot.control import Command, ControlLoop
from funcanon.robot.safety import SafetyLayer
from funcanon.robot.scene import RegisteredScene, TrackedScene
from funcanon.sim.camera import Camera, WorldCamera
from funcanon.sim.session import SessionPool
from funcanon.sim.world import World, true_pose
from services.gateway.drivers import FrankaTaskDriver, SceneItem, SimDriver
from services.gen.funcanon.v1 import sim_pb2
from services.sim.grpc_server import serve


def test_the_sim_driver_under_the_loop_lands_every_step_in_order_and_holds_where_the_arm_is() -> None:
    """No call is lost: the sim's step count is the sum of the steps sent (the driver's clock counts them), the arm
    gets where it was sent, and the e-stop holds the pose the sim measures."""
    pool = SessionPool(max_sessions=1, idle_timeout_s=60)
    server, port = serve(pool, "127.0.0.1", 0)
    driver = SimDriver(f"127.0.0.1:{port}", "put_in", seed=3)
    try:
        first = driver.stub.Observe(sim_pb2.SessionRequest(session_id=driver.session), timeout=10).step
        start, quat = driver.pose()
        loop = ControlLoop(driver, SafetyLayer(), rate_hz=100).start()
        loop.push([Command(np.add(start, [0.0, 0.05 * k / 50, 0.0]), quat, False) for k in range(1, 51)])  # 5 cm, 0.5 s
        time.sleep(1.2)
        loop.estop()
        loop.stop()
        obs = driver.stub.Observe(sim_pb2.SessionRequest(session_id=driver.session), timeout=10)
    finally:
        driver.close()
        server.stop(grace=1).wait()
        pool.close_all()
    assert obs.step - first == driver.stepped  # every step sent landed, once
    # each tick owed 2.4 steps: whole ones sent, the rest (less than one step) carried; the float sum of 2.4s can
    # fall a hair short of cycles x 2.4, so the step it would have made whole may be carried still
    assert 0 <= loop.stats.cycles * driver.per_tick - driver.stepped <= 1 + 1e-6
    assert driver.clock() == (obs.step - first) / 240.0  # the robot's time: the sim's, as stepped
    assert np.linalg.norm(np.array(obs.ee.position) - np.add(start, [0.0, 0.05, 0.0])) < 0.01
    assert np.linalg.norm(loop.last_sent()[:3, 3] - obs.ee.position) < 0.002  # held where the sim measured it


class Arm:
    """The FrankaDriver calls the task driver makes, on a hand that goes where it is told."""

    def __init__(self, fingers_apart: bool) -> None:
        self.position, self.quat = np.array([0.4, 0.0, 0.3]), np.array([1.0, 0, 0, 0])
        self.fingers_apart, self.closed = fingers_apart, False

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.position.copy(), self.quat.copy()

    def command(self, position: np.ndarray, quat: np.ndarray) -> None:
        self.position, self.quat = np.asarray(position, float), np.asarray(quat, float)

    def gripper(self, closed: bool) -> None:
        self.closed = closed

    def holding(self) -> bool:
        return self.closed and self.fingers_apart

    def tick(self) -> None: ...

    def close(self) -> None: ...


def driver(fingers_apart: bool) -> tuple[FrankaTaskDriver, Arm]:
    arm = Arm(fingers_apart)
    scene = [SceneItem("kettle", "kettle", "a" * 64), SceneItem("cup", "cup", "b" * 64)]
    poses = {"kettle": matrix(np.array([0.45, 0.0, 0.1]), np.array([0, 0, 0, 1.0])),
             "cup": matrix(np.array([0.5, 0.3, 0.1]), np.array([0, 0, 0, 1.0]))}
    return FrankaTaskDriver(arm, scene, RegisteredScene(poses)), arm  # type: ignore[arg-type]


def test_a_grasp_that_closed_on_something_carries_the_object_until_the_gripper_opens() -> None:
    d, arm = driver(fingers_apart=True)
    d.gripper(True)
    assert d.observe_grasp("kettle").held == "kettle"
    d.command(np.array([0.5, 0.2, 0.4]), arm.quat)
    seen = d.observe()
    assert np.allclose(seen.objects["kettle"][:3, 3], [0.55, 0.2, 0.2])  # moved with the hand
    assert np.allclose(seen.objects["cup"][:3, 3], [0.5, 0.3, 0.1])
    d.gripper(False)
    d.command(np.array([0.3, 0.0, 0.5]), arm.quat)
    assert d.observe().held is None and np.allclose(d.observe().objects["kettle"][:3, 3], [0.55, 0.2, 0.2])
    assert d.checks_success is False and d.success()[0] == []


def test_fingers_that_met_hold_nothing() -> None:
    d, _ = driver(fingers_apart=False)
    d.gripper(True)
    assert d.observe_grasp("kettle").held is None


class ClosedCamera(WorldCamera):
    closed = 0

    def close(self) -> None:
        self.closed += 1


@pytest.mark.xfail(strict=True, reason="since the kettles' spouts rise from their floor (issue 55) ICP follows "
                   "kettle 4 moved 4.5 cm to 4.2 mm but 10.5 degrees off (3 allowed): the tracker on the new shape")
def test_with_a_camera_an_object_moved_by_hand_is_followed_and_the_camera_closes_with_the_arm() -> None:
    import pybullet as pb

    with World(seed=0) as w:
        w.add_object("kettle", make_object("kettle", 4), (0.05, 0.05), yaw=0.7)
        w.step(60)
        camera = ClosedCamera(w, Camera(eye=(0.45, -0.45, 0.5), target=(0.05, 0.05, 0.05)))
        truth = true_pose(w, "kettle")
        arm = Arm(fingers_apart=True)
        d = FrankaTaskDriver(arm, [SceneItem("kettle", "kettle", "a" * 64)],  # type: ignore[arg-type]
                             TrackedScene({"kettle": truth}, {"kettle": make_object("kettle", 4).mesh}, camera))
        pb.resetBasePositionAndOrientation(w.bodies["kettle"].uid, (truth[:3, 3] + [0.04, -0.02, 0.0]).tolist(),
                                           w.pose("kettle")[1].tolist(), physicsClientId=w.client)
        dt, dr = pose_error(d.observe().objects["kettle"], true_pose(w, "kettle"))
        assert dt < 0.006 and dr < 3.0 and pose_error(truth, true_pose(w, "kettle"))[0] > 0.04
        d.close()
        assert camera.closed == 1
