"""The gateway's franka task driver over a stand-in arm (the real one is tested against franky-sim in
tests/test_stack.py): what it holds, where the held object goes, and that it claims no success."""

from __future__ import annotations

import numpy as np

from funcanon.transfer import matrix
from services.gateway.drivers import FrankaTaskDriver, SceneItem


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
    return FrankaTaskDriver(arm, scene, poses), arm  # type: ignore[arg-type]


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
