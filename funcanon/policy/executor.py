"""Closed-loop execution of a plan with the policy (action in the loop): for each AVO step, the frames of actor and
object, tracked poses (observed at every carried-out pose), a chunk from the policy, its first poses carried out
through the grasp measured when it closed (or, where the chunk leaps to the step's end, the previous chunk's next
poses: `chunking`); the progress channel ends a step, and every step has a time limit and a failure reason."""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from funcanon.decompose import decompose
from funcanon.decompose.segment import TASK_VERBS
from funcanon.objects.families import ProceduralObject
from funcanon.policy.chunking import ChunkFollower
from funcanon.policy.dataset import gripper_cloud
from funcanon.policy.model import FuncDiffuser, Observation
from funcanon.policy.perception import perceive
from funcanon.policy.verbs import verb_embedding
from funcanon.robot.control import EMPTY_GRIP_M, StepObserver, back_off_path, chunk_targets, close_on_arrival
from funcanon.robot.filtering import DEFAULT_WINDOW, PoseFilter
from funcanon.schemas import GRIPPER, RELEASE_AFTER, AVOStep
from funcanon.sim.camera import Camera, Recorder
from funcanon.sim.replay import follow, grasp_transform
from funcanon.sim.tasks import Scene, build_world, sample_scene, shortfall, succeeded
from funcanon.sim.tracking import DepthTracker, GroundTruthTracker, PoseTracker
from funcanon.sim.world import World
from funcanon.transfer import free_yaw, matrix

INSTRUCTIONS = {"put_in": "put the {object} in the {receptacle}",
                "pour": "pour water from the {actor} into the {target}",
                "water": "water the {target} with the {actor}"}
TRACKERS = ("ground_truth", "depth")


@dataclass
class ExecutionResult:
    task: str
    level: str
    seed: int
    success: bool
    subtask_success: list[bool]
    failure: str | None
    seconds: float
    instances: dict[str, tuple[str, int]]
    steps: list[dict[str, object]] = field(default_factory=list)
    regrasps: int = 0  # grasps run again after closing on nothing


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
            if kind == "ground_truth":
                t: PoseTracker = GroundTruthTracker(world, name, noise_m, noise_deg, seed=seed + k)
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


class PolicyRunner:
    """The policy with its inputs prepared: clouds as tensors, the verb embedded, a seeded sampler."""

    def __init__(self, model: FuncDiffuser, seed: int = 0) -> None:
        self.model = model
        self.device = next(model.parameters()).device
        self.generator = torch.Generator(device=self.device).manual_seed(seed)

    def chunk(self, poses: np.ndarray, actor_cloud: np.ndarray, object_cloud: np.ndarray, verb: str) -> np.ndarray:
        """(horizon, 11): the next relative poses (position + rot6d), gripper closed, progress."""
        t = lambda a: torch.as_tensor(a, dtype=torch.float32, device=self.device)[None]  # noqa: E731
        obs = Observation(t(poses), t(actor_cloud), t(object_cloud), t(verb_embedding(verb)))
        out: np.ndarray = self.model.sample(obs, generator=self.generator)[0].cpu().numpy()
        return out


def back_off(world: World, begin: np.ndarray, observer: StepObserver) -> None:
    """After a grasp that closed on nothing: open, follow `back_off_path` to `begin` (the TCP pose its step began
    at), then observe afresh so that the history holds no stale poses."""
    world.command_gripper(False)
    world.step(60)
    for waypoint in back_off_path(matrix(*world.ee_pose()), begin):
        world.move_to(waypoint[:3, 3], Rotation.from_matrix(waypoint[:3, :3]).as_quat())
    for _ in range(len(observer.poses())):
        observer()


def run_policy_episode(model: FuncDiffuser, task: str, level: str = "pose", seed: int = 0, split: str = "test",
                       tracker: str = "ground_truth", noise_m: float = 0.0, noise_deg: float = 0.0,
                       variant: str = "functional", record: str | Path | None = None,
                       replace: dict[str, ProceduralObject] | None = None, step_limit_s: float = 15.0,
                       monolithic: bool = False, categories: Mapping[str, str] | None = None,
                       scene: Scene | None = None, filter_window: int = DEFAULT_WINDOW,
                       grasp_attempts: int = 1) -> ExecutionResult:
    """One episode of `task` driven by the policy in closed loop. `categories` (role -> category) names the
    scene's categories as the sim service does (tasks.sample_scene); `scene` is used instead of a draw, placed
    as a data set's replay places it for `seed` (`funcanon.datagen.target_scene`: a training episode's own
    scene); `replace` puts a user's objects in place of the scene's (by role); `variant` picks the frames the
    policy was trained in; `monolithic` runs the task as one step (for a policy trained on `funcanon datagen
    --monolithic`); `filter_window` is how many readings each tracked pose is the mean of (1: none); `grasp_attempts`
    is how often a grasp may run whose fingers closed on nothing (`back_off` between), within the step's limit."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    if scene is None:
        scene = sample_scene(task, level, split, rng, categories)
    if replace:
        scene = Scene(task, {**scene.objects, **replace})
    instances = {r: (o.category, o.seed) for r, o in scene.objects.items()}
    plan = decompose(INSTRUCTIONS[task].format(**{r: o.category for r, o in scene.objects.items()}),
                     scene_objects=[o.category for o in scene.objects.values()])
    steps = plan.steps
    if monolithic:  # the whole task as one trajectory of the gripper in the last object's frame (an ablation)
        steps = [AVOStep(step=1, action=TASK_VERBS[task], actor=GRIPPER, object=steps[-1].object)]  # type: ignore[arg-type]
    by_name = {o.category: o for o in scene.objects.values()}
    subtasks: list[bool] = []
    failure: str | None = None
    log: list[dict[str, object]] = []
    cfg = model.config
    runner = PolicyRunner(model, seed)
    with build_world(scene, seed, rng) as world:
        recorder = Recorder().attach(world) if record is not None else None
        trackers = Trackers(world, list(by_name), tracker, noise_m, noise_deg, seed,
                            {n: o.mesh for n, o in by_name.items()}, filter_window)
        grasp: np.ndarray | None = None
        held_ever, regrasps = False, 0
        for step in steps:
            actor = None if step.actor == GRIPPER else by_name[step.actor]
            obj = by_name[step.object]
            a_perc = None if actor is None else perceive(actor.mesh, actor.category, step.action, "active",
                                                            variant, cfg.n_points)
            o_perc = perceive(obj.mesh, obj.category, step.action, "passive", variant, cfg.n_points)
            a_cloud = gripper_cloud(cfg.n_points) if a_perc is None else a_perc.cloud
            observer = StepObserver(tracked(world, trackers, obj.category, None if actor is None else actor.category),
                                    o_perc.frame.matrix, None if a_perc is None else a_perc.frame.matrix,
                                    cfg.obs_horizon, free_yaw(cfg.symmetric_yaw, o_perc.frame.symmetric))
            start, chunks, leaps, attempts = world.steps, 0, 0, 0
            begin = matrix(*world.ee_pose())
            while True:  # a grasp whose fingers close on nothing backs off and runs again (`grasp_attempts`)
                attempts += 1
                follower = ChunkFollower(cfg.n_action_steps)
                while not follower.done and (world.steps - start) * world.time_step < step_limit_s:
                    chunk = follower.next(runner.chunk(observer.poses(), a_cloud, o_perc.cloud, step.action))
                    chunks += 1
                    targets = chunk_targets(observer.object_world, chunk[:, :9],
                                            None if a_perc is None else a_perc.frame.matrix, grasp)
                    # the whole part of the chunk, then the step ends if its last pose is past 0.9 of the step:
                    # the progress channel runs ahead of the poses, so ending at the first pose past 0.9 stops short
                    follow(world, targets, close_on_arrival(chunk[:, 9] > 0.5, world.gripper_closed),
                           on_frame=observer)
                    held_ever = held_ever or world.held() is not None
                leaps += follower.leaps
                if step.action != "grasp":
                    break
                world.command_gripper(True)  # a grasp ends closed, as a place ends open
                world.step(90)
                if not follower.done or attempts >= grasp_attempts or world.gripper_opening() > EMPTY_GRIP_M:
                    break
                back_off(world, begin, observer)
                regrasps += 1
            done = follower.done
            entry: dict[str, object] = {"step": step.step, "action": step.action, "actor": step.actor,
                                        "object": step.object, "chunks": chunks, "leaps": leaps,
                                        "attempts": attempts,
                                        "seconds": round((world.steps - start) * world.time_step, 2),
                                        # where the step ended: the actor's frame in the object's (m), as last
                                        # observed (a grasp that missed says by how much)
                                        "ended_at": np.round(observer.poses()[-1, :3], 4).tolist()}
            if not done:
                failure = f"step {step.step} ({step.action}) ran past its {step_limit_s:.0f} s limit"
            if step.action == "grasp":
                if world.held() != obj.category:
                    failure = failure or f"step {step.step}: the grasp of the {obj.category} did not hold"
                grasp = grasp_transform(world, obj.category) if world.held() == obj.category else None
            if step.action in RELEASE_AFTER:
                world.command_gripper(False)
            world.step(240 if step is steps[-1] else 0)
            ok = failure is None and (step.action != "grasp" or grasp is not None)
            if step is steps[-1]:
                ok = ok and succeeded(world, scene)
                if failure is None and not ok:
                    failure = f"the task's success check failed: {shortfall(world, scene)}"
            subtasks.append(ok)
            log.append({**entry, "ok": ok})
            if failure is not None:
                break
        if recorder is not None and record is not None:
            recorder.save(record)
    if monolithic:
        subtasks = [held_ever, *subtasks]
    subtasks += [False] * (2 - len(subtasks))
    return ExecutionResult(task, level, seed, bool(all(subtasks) and failure is None), subtasks[:2], failure,
                           round(time.perf_counter() - t0, 2), instances, log, regrasps)

