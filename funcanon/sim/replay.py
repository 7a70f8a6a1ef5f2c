"""Open-loop replay of end-effector targets in the sim: how a transferred demonstration is validated."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from funcanon.geometry import matrix
from funcanon.sim.world import World


def approach(world: World, target: np.ndarray) -> None:
    """Go to a TCP target (4x4) in a straight line, after rising to its height where it is higher: what is held
    is carried over, not through, what stands between."""
    quat = Rotation.from_matrix(target[:3, :3]).as_quat()
    here = world.ee_pose()[0]
    if target[2, 3] > here[2] + 0.01:
        world.move_to(np.array([here[0], here[1], target[2, 3]]), quat, max_steps=960)
    world.move_to(target[:3, 3], quat, max_steps=960)


def follow(world: World, targets: np.ndarray, gripper_closed: np.ndarray, hz: float = 10.0, substeps: int = 4,
           on_frame: Callable[[], None] | None = None) -> float:
    """Command the TCP through `targets` (T, 4, 4) recorded at `hz`, interpolating between frames, and close or
    open the gripper as commanded; `on_frame` is called as each frame ends (to observe at the data's rate).
    Returns the largest IK residual (m): large where the trajectory was out of reach."""
    per_frame = world.steps_per_frame(hz)
    quats = Rotation.from_matrix(targets[:, :3, :3]).as_quat()
    worst = 0.0
    for k in range(len(targets)):
        if bool(gripper_closed[k]) != world.gripper_closed:
            world.command_gripper(bool(gripper_closed[k]))
        prev = max(k - 1, 0)
        slerp = Slerp([0.0, 1.0], Rotation.from_quat([quats[prev], quats[k]]))
        for u in np.arange(1, substeps + 1) / substeps:  # the recorded command held over the frame before it
            position = (1 - u) * targets[prev, :3, 3] + u * targets[k, :3, 3]
            worst = max(worst, world.command_pose(position, slerp(u).as_quat()))
            world.step(max(1, per_frame // substeps))
        if on_frame is not None:
            on_frame()
    return worst


def reachable(world: World, targets: np.ndarray, tolerance: float = 0.005) -> bool:
    """Whether the kinematic twin follows `targets` (T, 4, 4) from the arm's present joint targets."""
    q = world.arm_targets()
    for position, quat in zip(targets[:, :3, 3], Rotation.from_matrix(targets[:, :3, :3]).as_quat(), strict=True):
        q, err = world.kinematics.solve(q, position, quat)
        if err > tolerance:
            return False
    return True


def grasp_transform(world: World, name: str) -> np.ndarray:
    """The TCP's pose in object `name`'s body frame (4x4), as it is now."""
    p, q = world.pose(name)
    e, eq = world.ee_pose()
    return np.asarray(np.linalg.inv(matrix(p, q)) @ matrix(e, eq))
