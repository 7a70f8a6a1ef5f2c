"""The step machine's body in process: a PyBullet world stepped as the commands are carried out (no latency: a
chunk is asked for when the last is done), its objects seen by one tracker each, the gripper's TCP by the arm."""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from funcanon.geometry import matrix
from funcanon.perception.depth import DepthTracker, PoseTracker
from funcanon.perception.filtering import DEFAULT_WINDOW, PoseFilter
from funcanon.perception.ground_truth import GroundTruthTracker
from funcanon.policy.chunking import ActionChunk
from funcanon.robot.control import StepObserver, back_off_path, chunk_targets, close_on_arrival
from funcanon.rollout.steps import StepFrames
from funcanon.sim.camera import Camera
from funcanon.sim.replay import follow, grasp_transform
from funcanon.sim.world import World, true_pose

TRACKERS = ("ground_truth", "depth")


def scene_camera() -> Camera:
    """The fixed camera the depth tracker sees the table by: across the table from the robot, on its right, looking
    down at the workspace."""
    return Camera(eye=(0.55, -0.55, 0.65), target=(0.02, 0.0, 0.05))


class Trackers:
    """One tracker per object: ground truth (with noise) or depth images from a fixed camera; each reading passes
    through the object's `PoseFilter` (the mean of its last `window` readings, in the hand's frame while held)."""

    def __init__(self, world: World, names: list[str], kind: str, noise_m: float, noise_deg: float, seed: int,
                 meshes: dict[str, object], window: int = DEFAULT_WINDOW) -> None:
        if kind not in TRACKERS:
            raise ValueError(f"unknown tracker '{kind}': choose ground_truth or depth")
        self.world, self.kind = world, kind
        self.camera = scene_camera()
        self.trackers: dict[str, PoseTracker] = {}
        self.filters = {name: PoseFilter(window) for name in names}
        for k, name in enumerate(names):
            if name not in world.bodies:
                raise KeyError(f"no object named '{name}' in the world")
            if kind == "ground_truth":
                t: PoseTracker = GroundTruthTracker(partial(true_pose, world, name), noise_m, noise_deg, seed=seed + k)
                t.register(None, None, None, None)  # type: ignore[arg-type]
            else:
                # the table top is the world's z = 0
                t = DepthTracker(meshes[name], self.camera.pose, floor_z=0.0)  # type: ignore[arg-type]
                rgb, depth, seg = self.camera.rgbd(world)
                t.register(self.camera.K, rgb, depth, seg == world.bodies[name].uid)
            self.trackers[name] = t

    def pose(self, name: str) -> np.ndarray:
        held = self.world.held() == name
        hand = matrix(*self.world.ee_pose())
        if self.kind == "ground_truth":
            reading = self.trackers[name].track(None, None)  # type: ignore[arg-type]
        else:
            rgb, depth, seg = self.camera.rgbd(self.world)
            tracker = self.trackers[name]
            assert isinstance(tracker, DepthTracker)
            reading = tracker.follow(rgb, depth, hand, held, ignore=seg == self.world.robot)
        return self.filters[name](reading, hand if held else None)


def tracked(world: World, trackers: Trackers, obj: str, actor: str | None
            ) -> Callable[[], tuple[np.ndarray, np.ndarray]]:
    """A StepObserver's source in the sim: the object's body pose from its tracker, and the actor's from its tracker
    or, for the gripper, the TCP's pose."""
    def read() -> tuple[np.ndarray, np.ndarray]:
        o = trackers.pose(obj)
        return o, matrix(*world.ee_pose()) if actor is None else trackers.pose(actor)
    return read


class WorldBody:
    """A PyBullet world as the step machine's body: each part followed at the data's rate (observed as each pose
    ends), the gripper closed for 90 physics steps, the plan's end 240 steps of rest."""

    def __init__(self, world: World, trackers: Trackers) -> None:
        self.world, self.trackers = world, trackers
        self.held_ever = False  # whether the gripper held anything at the end of a part (a monolithic ablation's
        # first sub-task)

    def clock(self) -> float:
        return self.world.steps * self.world.time_step

    def hand(self) -> np.ndarray:
        return matrix(*self.world.ee_pose())

    def observer(self, obj: str, actor: str | None, frames: StepFrames, horizon: int,
                 free_yaw: bool) -> StepObserver:
        return StepObserver(tracked(self.world, self.trackers, obj, actor), frames.object_frame, frames.actor_frame,
                            horizon, free_yaw)

    def before_chunk(self) -> None:
        pass

    def carry_out(self, part: ActionChunk, ahead: ActionChunk | None, observer: StepObserver, frames: StepFrames,
                  grasp: np.ndarray | None) -> None:
        targets = chunk_targets(observer.object_world, part.poses, frames.actor_frame, grasp)
        follow(self.world, targets, close_on_arrival(part.closed, self.world.gripper_closed), on_frame=observer)
        self.held_ever = self.held_ever or self.world.held() is not None

    def finish_attempt(self, verb: str) -> dict[str, Any]:
        return {}

    def grip(self, closed: bool) -> None:
        self.world.command_gripper(closed)
        self.world.step(90 if closed else 0)

    def grasped(self, obj: str) -> np.ndarray | None:
        return grasp_transform(self.world, obj) if self.world.held() == obj else None

    def back_off(self, begin: np.ndarray) -> None:
        """Open, and follow `back_off_path` to `begin`."""
        self.world.command_gripper(False)
        self.world.step(60)
        for waypoint in back_off_path(self.hand(), begin):
            self.world.move_to(waypoint[:3, 3], Rotation.from_matrix(waypoint[:3, :3]).as_quat())

    def rest(self) -> None:
        self.world.step(240)
