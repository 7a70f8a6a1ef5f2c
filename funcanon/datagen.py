"""The augmented training set (the paper's component C at scale): expert demonstrations on base instances,
segmented into AVO steps, transferred through frames to training instances and categories, validated by
open-loop replay in the sim, and written as one npz file per episode with an index.

Layout of an output directory (documented in the README):
- `index.json`: settings and one entry per job (episode file, its SHA-256, success, instances, a transfer's source
  task);
- `episodes/<task>/<level>/<job>.npz`: per step k, `step<k>/relative` (T, 9: position + rot6d of the actor's
  frame in the object's frame), `actor_world`, `object_world`, `ee` (T, 7: position + quat_xyzw),
  `gripper` (T,: opening, m), `gripper_closed` (T,), `progress` (T,), `pushed` (T,: the arm was pushed off its
  commands then, in a data set made with `push_mm`; absent before), and `step<k>/meta` (JSON: verb, actor,
  object, their categories and mesh SHA-256);
- `meshes/<sha256>.npz`: `points` (N, 3, the object's body frame), and per (verb, role) used, `frame/<verb>/<role>`
  (4 x 4, in the body frame) and `mask/<verb>/<role>` (N,: the functional points);
- `base/<task>-<n>.npz`: the experts' base demonstrations (`Demonstration`), and `demos/<task>-<level>-<job>.npz`
  the validated replays (an entry's `demo`): what `derive` stores again for the other policy input.
A job whose file is missing, unreadable or not the one indexed is redone; a finished job is not.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from functools import cache
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from funcanon.decompose.segment import TASK_VERBS, segment
from funcanon.demonstration import Demonstration
from funcanon.geometry import matrices, matrix, observed_frame, rot6d, to_pose7
from funcanon.objects.families import ProceduralObject
from funcanon.objects.mesh_io import mesh_sha256
from funcanon.schemas import GRIPPER
from funcanon.sim import splits
from funcanon.sim.cavity import Cavity
from funcanon.sim.disturbance import Disturbance
from funcanon.sim.experts import grip_height, handle_grasp, world_points
from funcanon.sim.recording import record_demonstration
from funcanon.sim.replay import approach, follow, grasp_transform, reachable
from funcanon.sim.tasks import POUR_THRESHOLD, TASKS, Scene, build_world, instance, run_episode, sample_scene, succeeded
from funcanon.sim.world import World
from funcanon.transfer import (
    VARIANTS,
    Frame,
    StepTrajectory,
    approach_end,
    end_effector,
    express,
    flip,
    free_turns,
    gripper_flips,
    held_poses,
    object_frame,
    surface_cloud,
    transfer,
)

TRANSFER_LEVELS = ("instance", "category")
MESH_POINTS = 1024
POURING = {TASK_VERBS['pour'], TASK_VERBS['water']}  # the verbs whose replay may be aimed again
# 2: a kettle's pours start from the water task's demonstrations; 3: a missed pour is aimed again; 4: so is one that
# landed off the centre of the opening; 5: one that knocked its receiving object is not kept, and is replayed again
# raised by LIFT_M; 6: relative poses in a symmetric object's frame at world heading 0 (`observed_frame`); 7: the
# expert grasps a round object facing along the direction from the robot's base, not at its body's random yaw; 8: a
# transferred grasp that closed above its object is replayed lowered to the expert's grip (`grip_height`); 9: so is
# one that closed above the top of its object's handle (`_closed_above`)
FORMAT_VERSION = 10  # 10: liquid that leaves through the spouts (2.5 mm particles, spouts rooted at the floor)
# how far a kept demonstration may push its receiving object: the policy learns the actor's poses in that object's
# frame, and where the object was knocked the frame moved under them (data format 4 kept such pours: README)
STILL_M, STILL_DEG = 0.005, 5.0
# how much higher a pour that knocked its target is replayed: a watering can's pour carried onto a kettle by the
# frames brings the hand that holds the handle down onto a cup's rim (4 cm clears it: README)
LIFT_M = 0.04


@cache
def frame_of(category: str, seed: int, verb: str, role: str, variant: str) -> Frame:
    """A procedural instance's frame, computed once per process."""
    return object_frame(instance(category, seed).mesh, category, verb, role, variant)


def _frame(obj: ProceduralObject | None, verb: str, role: str, variant: str) -> Frame:
    return Frame.identity() if obj is None else frame_of(obj.category, obj.seed, verb, role, variant)


@dataclass
class TransferResult:
    success: bool
    subtask_success: list[bool]
    residual: float  # the largest IK residual of the replay (m)
    seconds: float
    demonstration: Demonstration = field(repr=False)
    replays: int = 1  # how many replays it took (more than one where a pour was aimed again or a grasp lowered)
    shift: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # m: how far the kept replay moved the pour
    miss: list[float] | None = None  # m: where its liquid came down against the opening's centre (a pour; None else)
    lowered: float = 0.0  # m: how far the kept replay lowered the grasp


def base_scene(task: str, categories: dict[str, str] | None = None) -> Scene:
    """The task's base instances (its pose level), the only ones the expert runs on for the data set; `categories`
    (role -> category) names a role's category, as the expert's episode names it (`sample_scene`: the pose level
    has one instance a role, so its draw is no draw). ValueError for an unknown role or category."""
    return sample_scene(task, "pose", "train", np.random.default_rng(0), categories)


def knocked(demo: Demonstration, scene: Scene) -> str | None:
    """Why `demo` is not kept where it pushed or tipped the task's receiving object (a pour's target, a place's
    receptacle) past STILL_M or STILL_DEG; None where that object stayed put."""
    name = scene.name(splits.roles(scene.task)[-1])
    moved, turned = demo.strayed(name)
    if moved > STILL_M or turned > STILL_DEG:
        return f"it knocked the {name} ({moved * 1000:.0f} mm, {turned:.0f} degrees)"
    return None


def transfer_episode(source: Demonstration, source_scene: Scene, target: Scene, seed: int, variant: str = "functional",
                     form: str = "frame", threshold: float = POUR_THRESHOLD, aim: int = 0,
                     centre_m: float = float("inf"), disturb: Disturbance | None = None) -> TransferResult:
    """Transfer every AVO step of `source` (recorded on `source_scene`) onto `target`, placed at random for `seed`,
    and replay it open loop; the result says whether the task succeeded and keeps the replay's demonstration.
    A step whose verb is not the target task's (a watering's pour onto a pour scene) is carried from the source's
    frames for its own verb to the target's frames for the target task's verb. Where a pour's liquid missed, or
    landed further than `centre_m` from the centre of the target's opening, it is replayed again up to `aim` times,
    the pouring step moved against the miss of the replay before: the open-loop counterpart of the expert's aim,
    which watches the stream (where the stream lands depends on the vessel, the tilt and the drop, which frames
    alone do not carry). A replay that knocked the receiving object is replayed raised by LIFT_M as well, and one
    whose grasp closed above its object lowered to the expert's grip (`_closed_above`), within the same `aim`
    replays. Of the replays that succeeded, the one that landed nearest the centre is kept; where none did, the one
    that got furthest (its grasp held), for its sub-task success. `disturb` pushes the arm off the replayed commands
    now and then (DART; the same pushes in every replay of the job)."""
    t0 = time.perf_counter()
    role_of = {source_scene.name(r): r for r in source_scene.objects}
    steps = _source_steps(source, source_scene, role_of, target, variant)
    shift, lowered, replays, kept = np.zeros(3), 0.0, 0, None
    while True:
        replays += 1
        r = _replay(steps, role_of, target, seed, variant, form, threshold, shift, lowered, source.hz,
                    bool(np.asarray(source.gripper_closed)[-1]), disturb)
        off = np.inf if r.miss is None else float(np.hypot(*r.miss))
        if kept is None or (r.done, r.held, -off) > (kept[0].done, kept[0].held, -kept[-1]):
            kept = (r, shift, lowered, off)  # the success nearest the centre, else the replay that got furthest
        if replays > aim:
            break
        if r.closed_high > 0.0:  # the fingers closed above the object: lower the grasp and try again
            lowered += r.closed_high
            continue
        if r.miss is None or (r.done and off <= centre_m):
            break
        lift = LIFT_M if r.held and knocked(r.demo, target) is not None else 0.0
        shift = shift + np.r_[-r.miss, lift]
    r, shift, lowered, _ = kept
    metres = (lambda v: [round(float(x), 4) for x in v])  # noqa: E731
    return TransferResult(r.done, [r.held, r.done], round(r.worst, 4), round(time.perf_counter() - t0, 2), r.demo,
                          replays, metres(shift), None if r.miss is None else metres(r.miss), round(lowered, 4))


def _source_steps(source: Demonstration, source_scene: Scene, role_of: dict[str, str], target: Scene, variant: str
                  ) -> list[StepTrajectory]:
    """The source's AVO steps, each in its actor's and object's frames (`role_of`: object name -> role), its verb
    the target task's where the source task's verb differs."""
    # what is replayed is what the expert commanded (the measured poses lag behind it)
    ee, command = np.asarray(source.ee), np.asarray(source.ee_command)
    closed = np.asarray(source.gripper_closed, dtype=bool)
    steps = []
    retarget = {TASK_VERBS[source_scene.task]: TASK_VERBS[target.task]}
    for seg in segment(source):
        sl, verb, a, o = slice(seg.start, seg.end + 1), seg.step.action, seg.step.actor, seg.step.object
        src_a = None if a == GRIPPER else source_scene.objects[role_of[a]]
        src_o = source_scene.objects[role_of[o]]
        moved = None if src_a is None else held_poses(command[sl], ee[sl], source.object_poses(a)[sl])
        steps.append(express(retarget.get(verb, verb), a, o, command[sl], moved, source.object_poses(o)[sl],
                             _frame(src_a, verb, "active", variant), _frame(src_o, verb, "passive", variant),
                             closed[sl]))
    return steps


@dataclass
class Replay:
    """One open-loop replay: success, whether every grasp held, the largest IK residual (m), the recorded
    demonstration; for a pour that held, where the liquid that left the vessel came down against the centre of the
    target's opening (mean, m; None otherwise); for a grasp that did not hold, how far above the expert's grip its
    fingers closed (m; 0 where they closed low enough)."""

    done: bool
    held: bool
    worst: float
    demo: Demonstration
    miss: np.ndarray | None
    closed_high: float = 0.0


def _replay(steps: list[StepTrajectory], role_of: dict[str, str], target: Scene, seed: int, variant: str, form: str,
            threshold: float, shift: np.ndarray, lowered: float, hz: float, release: bool,
            disturb: Disturbance | None = None) -> Replay:
    """One open-loop replay of `steps` on `target`, the pouring steps moved by `shift` (m: x, y and up) and the
    grasps lowered by `lowered` (m), the arm pushed by `disturb` (or not)."""
    rng = np.random.default_rng(seed)
    held, worst, miss, closed_high = True, 0.0, None, 0.0
    with build_world(target, seed, rng) as world:
        demo = record_demonstration(world, target.task, hz)
        if disturb is not None:
            disturb.attach(world, seed, hz)
        for st in steps:
            actor = None if st.actor == GRIPPER else target.objects[role_of[st.actor]]
            obj = target.objects[role_of[st.object]]
            o_frame = _frame(obj, st.verb, "passive", variant)
            o_world = matrix(*world.pose(obj.category)) @ o_frame.matrix
            a_frame, k0 = _frame(actor, st.verb, "active", variant), approach_end(st)
            move = shift if st.verb in POURING else np.r_[0.0, 0.0, -lowered] if st.verb == "grasp" else np.zeros(3)
            # the freedoms a transfer has: the turn of a symmetric object, the flip of a parallel gripper
            options = [(t, f) for t in free_turns(st, o_frame.symmetric, form) for f in gripper_flips(st.actor)]
            args = (world, st, actor, a_frame, o_world, o_frame, form)
            pick = next((o for o in options if reachable(world, _step_targets(*args, *o, move)[k0:])), options[0])
            if not world.gripper_closed and st.gripper_closed[k0]:
                world.command_gripper(True)
            approach(world, _step_targets(*args, *pick, move)[k0])
            # the grasp measured again after the approach: what is held settles in the fingers as it is carried
            targets = _step_targets(*args, *pick, move)[k0:]
            worst = max(worst, follow(world, targets, st.gripper_closed[k0:], hz))
            if st.verb == "grasp" and world.held() != obj.category:
                held = False
                closed_high = _closed_above(world, obj, targets, st.gripper_closed[k0:])
                break
        if held:  # the demonstration's last command (a place lets go after its step ends)
            world.command_gripper(release)
        world.step(240)  # released objects come to rest, the last of the stream lands
        done = held and succeeded(world, target, threshold) and knocked(demo, target) is None
        if held and target.task in ("pour", "water"):
            miss = _landing_miss(world, target)
    return Replay(bool(done), held, worst, demo, miss, closed_high)


def _closed_above(world: World, obj: ProceduralObject, targets: np.ndarray, closed: np.ndarray) -> float:
    """How far above the expert's grip of `obj` the TCP was sent where the gripper closed (m; 0 where it was no
    higher, or never closed): its body's `grip_height`, or the top of its handle's arc where the expert pinches a
    handle (`handle_grasp`). A can's grasp carried by the frames onto a flat cookie closes 2 cm over it, a watering
    can's onto a teapot's handle, which rises 3 cm less above the handle's functional point, 3 cm over that."""
    closing = np.flatnonzero(np.asarray(closed, dtype=bool))
    if len(closing) == 0:
        return 0.0
    if bool(np.any(obj.labels == "handle")):
        grip = float(world_points(world, obj.category, handle_grasp(obj).point)[2])
    else:
        grip = float(world.pose(obj.category)[0][2]) + grip_height(obj)
    return max(0.0, float(targets[closing[0], 2, 3]) - grip)


def _landing_miss(world: World, scene: Scene) -> np.ndarray | None:
    """Where the liquid that left the actor came down, mean, against the centre of the target's opening (m, world
    horizontal); None where none left it."""
    actor, target = scene.objects["actor"], scene.objects["target"]
    out = ~Cavity.of(actor).contains(world.particle_positions(frame=actor.category))
    if not out.any():
        return None
    centre = world_points(world, target.category, np.array([*Cavity.of(target).center, 0.0]))
    return np.asarray(world.particle_positions()[out, :2].mean(axis=0) - centre[:2])


def _step_targets(world: World, st: StepTrajectory, actor: ProceduralObject | None, a_frame: Frame,
                  o_world: np.ndarray, o_frame: Frame, form: str, turn: float, angle: float,
                  shift: np.ndarray) -> np.ndarray:
    """TCP targets that carry a step onto the target object at `o_world`, through the grasp as it is now,
    turned by `turn` about a symmetric object, flipped by `angle` about the gripper's approach axis and moved by
    `shift` (m: x, y and up)."""
    grasp = None if actor is None else grasp_transform(world, actor.category)
    tcp = flip(end_effector(transfer(st, o_world, o_frame.symmetric, form, turn), st.actor, a_frame, grasp), angle)
    tcp[:, :3, 3] += shift
    return tcp


def episode_arrays(demo: Demonstration, scene: Scene, variant: str, monolithic: bool = False) -> dict[str, np.ndarray]:
    """A validated demonstration as the data set stores it: per AVO step (or, `monolithic`, the whole task as
    one step of the gripper in the task's last object's frame) the actor's frame in the object's frame, as the policy
    reads it (`observed_frame`: a symmetric object's at world heading 0)."""
    by_name = {o.category: o for o in scene.objects.values()}
    segs = segment(demo)
    if monolithic:
        last = segs[-1].step.object
        cuts = [(TASK_VERBS[demo.task], GRIPPER, last, 0, len(demo) - 1)]
    else:
        cuts = [(s.step.action, s.step.actor, s.step.object, s.start, s.end) for s in segs]
    ee, closed, opening = np.asarray(demo.ee), np.asarray(demo.gripper_closed, bool), np.asarray(demo.gripper)
    pushed = np.asarray(demo.pushed, bool) if len(demo.pushed) == len(demo) else np.zeros(len(demo), bool)
    out: dict[str, np.ndarray] = {}
    for k, (verb, a, o, start, end) in enumerate(cuts):
        sl = slice(start, end + 1)
        actor = None if a == GRIPPER else by_name[a]
        o_frame = _frame(by_name[o], verb, "passive", variant)
        st = express(verb, a, o, ee[sl], None if actor is None else demo.object_poses(a)[sl], demo.object_poses(o)[sl],
                     _frame(actor, verb, "active", variant), o_frame, closed[sl])
        seen = [observed_frame(m @ o_frame.matrix, o_frame.symmetric) for m in matrices(demo.object_poses(o)[sl])]
        relative = np.linalg.inv(np.stack(seen)) @ st.actor_world
        meta = {"verb": verb, "actor": a, "object": o,
                "actor_category": a if actor is None else actor.category, "object_category": by_name[o].category,
                "actor_mesh_sha256": None if actor is None else mesh_sha256(actor.mesh),
                "object_mesh_sha256": mesh_sha256(by_name[o].mesh)}
        out.update({f"step{k}/relative": rot6d(relative), f"step{k}/actor_world": to_pose7(st.actor_world),
                    f"step{k}/object_world": to_pose7(matrices(demo.object_poses(o)[sl])), f"step{k}/ee": ee[sl],
                    f"step{k}/gripper": opening[sl], f"step{k}/gripper_closed": closed[sl],
                    f"step{k}/pushed": pushed[sl],
                    f"step{k}/progress": st.progress, f"step{k}/meta": np.asarray(json.dumps(meta))})
    return out


def mesh_arrays(obj: ProceduralObject, uses: list[tuple[str, str]] | list[list[str]], variant: str
                ) -> dict[str, np.ndarray]:
    """An object's point cloud (body frame, sampled once) and its frame and functional mask per (verb, role)."""
    out: dict[str, np.ndarray] = {}
    for verb, role in uses:
        points, mask = surface_cloud(obj.mesh, obj.category, verb, role, variant, MESH_POINTS)
        out["points"] = points.astype(np.float32)
        out[f"mask/{verb}/{role}"] = mask
        out[f"frame/{verb}/{role}"] = frame_of(obj.category, obj.seed, verb, role, variant).matrix
    return out


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> str:
    """Write atomically (a temporary file renamed into place); returns the file's SHA-256."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)  # type: ignore[arg-type]
    os.replace(tmp, path)
    return file_sha256(path)


def file_sha256(path: Path) -> str:
    """The SHA-256 of a file's bytes (episodes in the index, checkpoints in bench results)."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def intact(path: Path, sha: str | None) -> bool:
    """Whether an episode file is there, is the one indexed and loads."""
    try:
        if sha is None or file_sha256(path) != sha:
            return False
        with np.load(path, allow_pickle=False) as z:
            return all(z[k] is not None for k in z.files)
    except (OSError, ValueError):
        return False


@dataclass(frozen=True)
class Job:
    """One episode of the data set: a base demonstration (level `pose`) or a transfer of one."""

    task: str
    base: int  # which base demonstration
    level: str
    copy: int  # which target scene, for a transfer

    @property
    def key(self) -> str:
        return f"{self.task}/{self.level}/{self.base:04d}-{self.copy:02d}"


@dataclass
class Settings:
    tasks: list[str]
    base_demos: int
    per_demo: int
    split: str
    frames: str
    monolithic: bool
    seed: int
    form: str = "frame"
    aim: int = 2  # replays again where a pour missed, aimed against the miss (`transfer_episode`)
    centre_m: float = 0.015  # ... or where it landed further than this from the centre of the target's opening
    push_m: float = 0.0  # DART: push the arm this far (std per axis) off what is commanded now and then; 0: never
    push_deg: float = 0.0  # ... and turn it this much
    # role -> category: the base demonstrations on that category's instance 0 instead of the task's base instance
    # (a deployment's own task demonstrated: the stack's kettle -> cup)
    base_categories: dict[str, str] = field(default_factory=dict)

    @property
    def disturbance(self) -> Disturbance | None:
        """The pushes every episode is recorded under, or None."""
        return Disturbance(self.push_m, self.push_deg) if self.push_m > 0 or self.push_deg > 0 else None

    def as_dict(self) -> dict[str, Any]:
        return {**self.__dict__, "format_version": FORMAT_VERSION}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Settings:
        """The settings an index was made with (`as_dict`); those it predates take their defaults."""
        return cls(**{k: v for k, v in d.items() if k != "format_version"})

    def made(self, index: dict[str, Any]) -> bool:
        """Whether `index` (an index.json) was made with these settings and this format."""
        old = index.get("settings", {})
        try:
            return old.get("format_version") == FORMAT_VERSION and Settings.from_dict(old) == self
        except TypeError:  # settings this code does not know
            return False


def _seed(settings: Settings, job: Job, purpose: int) -> int:
    words = [settings.seed, TASKS.index(job.task), job.base, ("pose", *TRANSFER_LEVELS).index(job.level), job.copy,
             purpose]
    return int(np.random.SeedSequence(words).generate_state(1)[0])


def target_scene(settings: Settings, job: Job) -> tuple[Scene, int]:
    """A job's scene and the seed its replay places it with (`build_world(scene, seed, default_rng(seed))`): what
    reruns one of the data set's episodes on the same scene."""
    tseed = _seed(settings, job, 1)
    scene = base_scene(job.task, settings.base_categories) if job.level == "pose" else \
        sample_scene(job.task, job.level, settings.split, np.random.default_rng(tseed))
    return scene, tseed


def source_demo(settings: Settings, out: Path, task: str, base: int) -> Demonstration | None:
    """Base demonstration `base` of `task` (the expert on the base instances, pose level, training split), kept
    in `out/base/` once recorded; None where the expert failed it."""
    path = _base_path(out, task, base)
    failed = path.with_suffix(".failed")
    if failed.exists():
        return None
    if path.exists():
        try:
            return Demonstration.load(path)
        except (OSError, ValueError, KeyError):
            pass  # a partial file: record it again (the expert is deterministic for its seed)
    r = run_episode(task, "pose", _seed(settings, Job(task, base, "pose", 0), 0), split="train", demo=True,
                    categories=settings.base_categories)
    if not r.success or r.demonstration is None or \
            knocked(r.demonstration, base_scene(task, settings.base_categories)) is not None:
        failed.parent.mkdir(parents=True, exist_ok=True)
        failed.touch()
        return None
    _save_demo(r.demonstration, path)
    return r.demonstration


def _base_path(out: Path, task: str, base: int) -> Path:
    return out / "base" / f"{task}-{base:04d}.npz"


def _save_demo(demo: Demonstration, path: Path) -> None:
    """Write atomically: a reader (another method's data set, `derive`) never sees half a file."""
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
    demo.save(tmp)
    os.replace(tmp, path)


def source_task(task: str, scene: Scene, categories: dict[str, str] | None = None) -> str:
    """Whose base demonstration a transfer onto `scene` starts from: the task's own, except that a pour by a
    spouted vessel (a kettle) starts from the water task's (a watering can's pour through its outlet carries
    onto another outlet; a mug's over its rim leaves a rim's radius from its frame) where the base
    demonstrations' vessel (`base_scene(task, categories)`) has no spout."""
    if task == "pour" and scene.objects["actor"].outlet is not None and \
            base_scene(task, categories).objects["actor"].outlet is None:
        return "water"
    return task


def run_job(settings: Settings, job: Job, out: Path) -> dict[str, Any]:
    """Do one job and write its episode; returns its index entry."""
    t0 = time.perf_counter()
    entry: dict[str, Any] = {"task": job.task, "level": job.level, "base": job.base, "copy": job.copy}
    scene, tseed = target_scene(settings, job)
    source = source_task(job.task, scene, settings.base_categories)
    demo = source_demo(settings, out, source, job.base)
    if demo is None:
        return {**entry, "success": False, "reason": f"the expert's base demonstration of {source} failed",
                "file": None}
    run = "replay"
    if job.level == "pose" and settings.disturbance is not None:  # the expert again, on the same scene, pushed
        r = run_episode(job.task, "pose", _seed(settings, job, 0), split="train", demo=True,
                        categories=settings.base_categories, disturb=settings.disturbance)
        assert r.demonstration is not None
        result_demo, ok, sub, run = r.demonstration, r.success, r.subtask_success, "pushed expert's episode"
        ok = ok and knocked(result_demo, scene) is None
    elif job.level == "pose":
        result_demo, ok, sub = demo, True, [True, True]
    else:
        t = transfer_episode(demo, base_scene(source, settings.base_categories), scene, tseed, settings.frames,
                             settings.form, aim=settings.aim, centre_m=settings.centre_m, disturb=settings.disturbance)
        result_demo, ok, sub = t.demonstration, t.success, t.subtask_success
        entry.update(residual=t.residual, source=source, replays=t.replays, shift=t.shift, miss=t.miss,
                     lowered=t.lowered)
    entry.update(success=ok, subtask_success=sub, seconds=round(time.perf_counter() - t0, 2),
                 instances={role: [o.category, o.seed] for role, o in scene.objects.items()})
    if not ok:
        return {**entry, "reason": f"the {run} failed: {knocked(result_demo, scene) or 'the task was not done'}",
                "file": None}
    if result_demo is demo:  # the base demonstration itself, kept in base/
        kept = _base_path(out, source, job.base)
    else:
        kept = out / "demos" / f"{job.key.replace('/', '-')}.npz"
        kept.parent.mkdir(parents=True, exist_ok=True)
        _save_demo(result_demo, kept)
    path = out / "episodes" / f"{job.key}.npz"
    entry["file"], entry["demo"] = str(path.relative_to(out)), str(kept.relative_to(out))
    entry["sha256"] = write_npz(path, episode_arrays(result_demo, scene, settings.frames, settings.monolithic))
    entry["meshes"] = [[o.category, o.seed, _uses(job.task, o, scene)] for o in scene.objects.values()]
    return entry


def write_meshes(out: Path, entry: dict[str, Any], variant: str) -> None:
    """Add the point clouds, frames and masks of an episode's objects to `out/meshes/` (one writer: the main
    process), keeping what other tasks put there."""
    for category, seed, uses in entry.get("meshes", []):
        obj = instance(category, seed)
        path = out / "meshes" / f"{mesh_sha256(obj.mesh)}.npz"
        have: dict[str, np.ndarray] = {}
        if path.exists():
            try:
                with np.load(path, allow_pickle=False) as z:
                    have = {k: z[k] for k in z.files}
            except (OSError, ValueError):
                have = {}
        missing = [(v, r) for v, r in uses if f"frame/{v}/{r}" not in have]
        if missing:
            write_npz(path, {**have, **mesh_arrays(obj, missing, variant)})


def _uses(task: str, obj: ProceduralObject, scene: Scene) -> list[list[str]]:
    """The (verb, role) frames an object takes in a task: grasped and acting, or receiving."""
    verb = TASK_VERBS[task]
    first = splits.roles(task)[0]
    return [["grasp", "passive"], [verb, "active"]] if scene.objects[first] is obj else [[verb, "passive"]]


def jobs(settings: Settings) -> list[Job]:
    out = []
    for task in settings.tasks:
        for base in range(settings.base_demos):
            out.append(Job(task, base, "pose", 0))
            out += [Job(task, base, lv, c) for lv in TRANSFER_LEVELS for c in range(settings.per_demo)]
    return out


def _worker(args: tuple[Settings, Job, Path]) -> tuple[str, dict[str, Any]]:
    settings, job, out = args
    return job.key, run_job(settings, job, out)


def generate(settings: Settings, out: Path, workers: int = 2,
             progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Build (or resume) the data set in `out`; returns the index."""
    validate(settings)
    index = _index(settings, out)
    todo = [j for j in jobs(settings) if not _finished(index["jobs"].get(j.key), out)]
    total, done = len(jobs(settings)), len(jobs(settings)) - len(todo)
    if progress:
        progress(done, total)
    # the base demonstrations first: every transfer reads one
    for phase in ([j for j in todo if j.level == "pose"], [j for j in todo if j.level != "pose"]):
        for key, entry in _map(workers, [(settings, j, out) for j in phase]):
            index["jobs"][key] = entry
            write_meshes(out, entry, settings.frames)
            done += 1
            _write_index(out, index)
            if progress:
                progress(done, total)
    return index


def derive(src: Path, out: Path, monolithic: bool) -> dict[str, Any]:
    """The data set `generate` would make in `out` with `src`'s settings but `monolithic` (the whole task as one
    step, or per AVO step), made from `src`'s kept replays without running them again: the replays, and which of
    them validate, do not depend on how the policy reads them. Returns the index; ValueError where `src` is not a
    finished data set that kept its replays (one made before they were kept: generate it instead)."""
    try:
        old = json.loads((src / "index.json").read_text())
        settings = Settings.from_dict(old["settings"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{src} holds no data set to derive from ({e})") from e
    if not settings.made(old):
        raise ValueError(f"{src} was made by another data format: generate it again")
    settings = replace(settings, monolithic=monolithic)
    index = _index(settings, out)
    for job in jobs(settings):
        entry = old["jobs"].get(job.key)
        if entry is None:
            raise ValueError(f"{src} is not finished ({job.key} is not done): generate it first")
        if entry.get("file") is not None:
            if "demo" not in entry:
                raise ValueError(f"{src} predates kept replays ({job.key} has none): generate the data set instead")
            try:
                demo = Demonstration.load(src / entry["demo"])
            except (OSError, ValueError, KeyError) as e:
                raise ValueError(f"{src}: the replay of {job.key} cannot be read ({e})") from e
            arrays = episode_arrays(demo, target_scene(settings, job)[0], settings.frames, monolithic)
            entry = {**entry, "sha256": write_npz(out / entry["file"], arrays)}
        index["jobs"][job.key] = entry
    for folder in ("base", "demos", "meshes"):  # meshes: the same objects and uses
        share_files(src / folder, out / folder)
    _write_index(out, index)
    return index


def _index(settings: Settings, out: Path) -> dict[str, Any]:
    """The index in `out` to carry on (or a new one); ValueError where `out` holds another data set."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "index.json"
    if not path.exists():
        return {"settings": settings.as_dict(), "jobs": {}}
    old: dict[str, Any] = json.loads(path.read_text())
    if not settings.made(old):
        raise ValueError(f"{out} holds a data set made with other settings: use another --out")
    return old


def _write_index(out: Path, index: dict[str, Any]) -> None:
    tmp = out / "index.tmp"
    tmp.write_text(json.dumps(index, indent=1))
    os.replace(tmp, out / "index.json")


def share_files(src: Path, dst: Path) -> None:
    """Hard-link (or copy) into `dst` the files of `src` it lacks (every file here is written by renaming a new one
    into place, so a link never sees a change): the experts' base demonstrations, which depend on the task, the
    demonstration's number and the seed only, are recorded once for every data set."""
    if not src.is_dir():
        return
    dst.mkdir(parents=True, exist_ok=True)
    for f in src.iterdir():
        if f.is_file() and not f.name.startswith(".") and not (dst / f.name).exists():
            try:
                os.link(f, dst / f.name)
            except OSError:
                shutil.copy2(f, dst / f.name)


def _finished(entry: dict[str, Any] | None, out: Path) -> bool:
    if entry is None:
        return False
    if entry.get("file") is None:
        return True  # done, and failed: nothing to write
    return intact(out / entry["file"], entry.get("sha256"))


def _map(workers: int, args: list[tuple[Settings, Job, Path]]) -> Iterator[tuple[str, dict[str, Any]]]:
    if workers <= 1 or len(args) <= 1:
        yield from map(_worker, args)
        return
    with get_context("spawn").Pool(workers) as pool:
        yield from pool.imap_unordered(_worker, args, chunksize=1)


def validate(settings: Settings) -> None:
    unknown = [t for t in settings.tasks if t not in TASKS]
    if unknown or not settings.tasks:
        raise ValueError(f"unknown task '{','.join(unknown)}': choose from {', '.join(TASKS)}")
    if settings.frames not in VARIANTS:
        raise ValueError(f"unknown frames '{settings.frames}': choose one of {', '.join(VARIANTS)}")
    if settings.split not in splits.SPLITS:
        raise ValueError(f"unknown split '{settings.split}': choose train or test")
    if settings.base_demos < 1 or settings.per_demo < 0 or settings.aim < 0 or not settings.centre_m >= 0:
        raise ValueError("--base-demos must be at least 1, --per-demo, --aim and --centre-mm at least 0")
    if not (settings.push_m >= 0 and settings.push_deg >= 0):
        raise ValueError("--push-mm and --push-deg must be at least 0")
    for task in settings.tasks if settings.base_categories else []:  # a role or category unknown says which
        base_scene(task, settings.base_categories)


def summary(index: dict[str, Any]) -> dict[str, Any]:
    """Episodes and transfer success per task and level."""
    table: dict[str, Any] = {}
    for e in index["jobs"].values():
        row = table.setdefault(f"{e['task']}/{e['level']}", {"jobs": 0, "validated": 0})
        row["jobs"] += 1
        row["validated"] += bool(e["success"])
    for row in table.values():
        row["success_rate"] = round(row["validated"] / row["jobs"], 3)
    return {"episodes": sum(r["validated"] for r in table.values()), "jobs": len(index["jobs"]), "levels": table}
