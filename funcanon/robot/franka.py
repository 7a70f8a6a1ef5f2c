"""The real robot: a Franka Panda through franky-control (the Python wrapper of libfranka). Poses are the flange's
end effector in the robot's base frame. Each command replaces the motion in flight (franky's asynchronous
CartesianMotion, with its own jerk-limited trajectory generation), so the control loop can stream targets.

libfranka refuses a kernel without real-time scheduling; `realtime_ignore` tells it to go on anyway. That is
for simulators and development machines, never for a real arm, so it is off by default. libfranka also moves
the thread that connects to SCHED_FIFO at the highest priority, and every thread or process started from it
later inherits that; with `realtime_ignore` the driver puts the thread back as it was (on a 2-core machine a
spinning real-time process starves everything else)."""

from __future__ import annotations

import contextlib
import os
import time
from typing import Any

import numpy as np


class FrankaDriver:
    """A Driver (funcanon.robot.control) for franky: `tick` does nothing, the robot runs in real time."""

    def __init__(self, host: str, realtime_ignore: bool = False, dynamics_factor: float = 0.1,
                 gripper: bool = True, grasp_width_m: float = 0.0, grasp_force_n: float = 20.0,
                 update_s: float = 0.05) -> None:
        import franky  # the real-robot dependency, loaded only by those who drive one

        self._franky = franky
        config = franky.RealtimeConfig.Ignore if realtime_ignore else franky.RealtimeConfig.Enforce
        policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
        self.robot: Any = franky.Robot(host, realtime_config=config)
        if realtime_ignore:
            os.sched_setscheduler(0, policy, param)
        self.robot.relative_dynamics_factor = dynamics_factor
        self.gripper_device: Any = franky.Gripper(host) if gripper else None
        self.grasp_width_m, self.grasp_force_n = grasp_width_m, grasp_force_n
        self._closed: bool | None = None
        self._grasping: Any = None  # franky's BoolFuture of the grasp in flight
        self.update_s = update_s
        self._sent: tuple[np.ndarray, np.ndarray] | None = None
        self._sent_at = 0.0

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The end effector's position and quaternion (x, y, z, w) in the base frame."""
        p = self.robot.current_cartesian_state.pose.end_effector_pose
        return np.asarray(p.translation, float), np.asarray(p.quaternion, float)

    def command(self, position: np.ndarray, quat: np.ndarray) -> None:
        """Replace the motion in flight, when the target moved (0.5 mm or 0.5 degrees) and the last replacement
        is `update_s` old: franky re-plans from the measured state each time, and re-planning at the loop's
        100 Hz makes the arm overshoot (measured on franky-sim: 19 cm for a 10 cm step)."""
        p, q = np.asarray(position, float), np.asarray(quat, float)
        now = time.monotonic()
        if self._sent is not None:
            moved = np.linalg.norm(p - self._sent[0]) > 5e-4 or 2 * np.arccos(min(1.0, abs(float(q @ self._sent[1])))) \
                > np.radians(0.5)
            if not moved or now - self._sent_at < self.update_s:
                return
        self._move(p, q, now)

    def hold(self) -> tuple[np.ndarray, np.ndarray]:
        """Stop where the arm is: the measured pose replaces the motion in flight at once (no wait for
        `update_s`), so the arm brakes within its dynamics limits instead of finishing the last target."""
        p, q = self.pose()
        self._move(p, q, time.monotonic())
        return p, q

    def _move(self, p: np.ndarray, q: np.ndarray, now: float) -> None:
        f = self._franky
        self.robot.move(f.CartesianMotion(f.Affine(p, q), f.ReferenceType.Absolute), asynchronous=True)
        self._sent, self._sent_at = (p, q), now

    def gripper(self, closed: bool) -> None:
        if self.gripper_device is None or closed == self._closed:
            return
        self._closed = closed
        if closed:
            self._grasping = self.gripper_device.grasp_async(self.grasp_width_m, 0.05, self.grasp_force_n,
                                                             epsilon_outer=0.08)
        else:
            self._grasping = None
            self.gripper_device.open_async(0.05)

    def holding(self, timeout_s: float = 3.0, empty_width_m: float = 0.002) -> bool:
        """Whether the closed gripper holds something: it finished closing (waited for up to `timeout_s`) with the
        fingers stopped at least `empty_width_m` apart (closed on nothing, they meet)."""
        if self.gripper_device is None or not self._closed:
            return False
        if self._grasping is not None:
            self._grasping.wait(timeout_s)
        return float(self.gripper_device.width) >= empty_width_m

    def tick(self) -> None:
        """A real arm needs nothing per cycle."""

    def close(self) -> None:
        """Stop the motion in flight and let go of the connections. The robot serves one client at a time: a
        driver kept alive after closing (a failed test's traceback holds it) would leave the next one waiting to
        connect for ever, so the franky objects are dropped here, not when the driver is collected."""
        with contextlib.suppress(Exception):  # libfranka raises when no motion runs: nothing to stop
            self.robot.stop()
        self.robot, self.gripper_device, self._grasping = None, None, None
