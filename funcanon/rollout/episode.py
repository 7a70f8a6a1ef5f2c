"""One sim episode of a task driven by the policy in closed loop, in process: the scene drawn (or given), the
instruction decomposed, the step machine run on a PyBullet world with tracked poses, and the task's success
checked by the sim."""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from funcanon.decompose import decompose
from funcanon.decompose.segment import TASK_VERBS
from funcanon.objects.families import ProceduralObject
from funcanon.perception.filtering import DEFAULT_WINDOW
from funcanon.policy.model import FuncDiffuser
from funcanon.rollout.local import LocalPolicy
from funcanon.rollout.steps import LoopSettings, run_plan
from funcanon.rollout.world import Trackers, WorldBody
from funcanon.schemas import GRIPPER, AVOStep
from funcanon.sim.camera import Recorder
from funcanon.sim.tasks import Scene, build_world, sample_scene, shortfall, succeeded

INSTRUCTIONS = {"put_in": "put the {object} in the {receptacle}",
                "pour": "pour water from the {actor} into the {target}",
                "water": "water the {target} with the {actor}"}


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
    is how often a grasp may run that did not hold, within the step's limit."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    if scene is None:
        scene = sample_scene(task, level, split, rng, categories)
    if replace:
        scene = Scene(task, {**scene.objects, **replace})
    instances = {r: (o.category, o.seed) for r, o in scene.objects.items()}
    steps = decompose(INSTRUCTIONS[task].format(**{r: o.category for r, o in scene.objects.items()}),
                      scene_objects=[o.category for o in scene.objects.values()]).steps
    if monolithic:  # the whole task as one trajectory of the gripper in the last object's frame (an ablation)
        steps = [AVOStep(step=1, action=TASK_VERBS[task], actor=GRIPPER, object=steps[-1].object)]  # type: ignore[arg-type]
    by_name = {o.category: o for o in scene.objects.values()}
    cfg = model.config
    settings = LoopSettings(cfg.obs_horizon, cfg.n_action_steps, cfg.symmetric_yaw, step_limit_s, grasp_attempts)
    with build_world(scene, seed, rng) as world:
        recorder = Recorder().attach(world) if record is not None else None
        trackers = Trackers(world, list(by_name), tracker, noise_m, noise_deg, seed,
                            {n: o.mesh for n, o in by_name.items()}, filter_window)
        body = WorldBody(world, trackers)
        outcome = run_plan(steps, body, LocalPolicy(model, by_name, variant, seed), settings)
        subtasks = [r.ok for r in outcome.steps]
        failure = outcome.failure
        if failure is None:
            subtasks[-1] = succeeded(world, scene)
            if not subtasks[-1]:
                failure = f"the task's success check failed: {shortfall(world, scene)}"
        if recorder is not None and record is not None:
            recorder.save(record)
    log = [r.as_dict() for r in outcome.steps]
    for entry, ok in zip(log, subtasks, strict=True):
        entry["ok"] = ok
    if monolithic:
        subtasks = [body.held_ever, *subtasks]
    subtasks += [False] * (2 - len(subtasks))
    return ExecutionResult(task, level, seed, bool(all(subtasks) and failure is None), subtasks[:2], failure,
                           round(time.perf_counter() - t0, 2), instances, log, outcome.regrasps)
