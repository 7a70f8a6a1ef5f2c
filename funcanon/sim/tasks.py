"""The sim benchmark's three tasks (the paper's T1-T3), their scenes at each variation level and their success
checks; `run_episode` runs one episode with the scripted expert.

| task     | roles                | sub-tasks                     | success                                        |
| put_in   | object, receptacle   | grasp A; place A in B         | A released and at rest inside B's volume       |
| pour     | actor, target        | grasp A; pour A into B        | >= threshold of the particles in B's cavity    |
| water    | actor, target        | grasp A; water B with A       | >= threshold of the particles in B's cavity    |
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import Delaunay
from scipy.spatial.transform import Rotation

from funcanon.demonstration import Demonstration
from funcanon.objects import CATEGORIES, make_object
from funcanon.objects.families import ProceduralObject
from funcanon.sim import splits
from funcanon.sim.camera import Recorder
from funcanon.sim.cavity import Cavity, fraction_inside, pour_liquid
from funcanon.sim.disturbance import Disturbance
from funcanon.sim.experts import pour_expert, put_in_expert
from funcanon.sim.recording import record_demonstration
from funcanon.sim.world import ROBOT_BASE, World

TASKS = ("put_in", "pour", "water")
ROLES = {"put_in": ("object", "receptacle"), "pour": ("actor", "target"), "water": ("actor", "target")}  # (A, B)
WORKSPACE_X = (-0.15, 0.2)
WORKSPACE_Y = (-0.3, 0.3)
REACH = 0.8  # m from the robot's base, horizontally: where a top-down grasp at a tall vessel's handle still reaches
PARTICLES = 20
POUR_THRESHOLD = 0.6
AT_REST = 0.05  # m/s: an object slower than this has come to rest
COLOURS = [(0.85, 0.2, 0.15, 1.0), (0.25, 0.45, 0.85, 1.0)]


@dataclass
class EpisodeResult:
    task: str
    level: str
    seed: int
    success: bool
    subtask_success: list[bool]
    sim_steps: int
    seconds: float
    step_seconds: float  # of `seconds`, the time spent stepping the physics
    instances: dict[str, tuple[str, int]]  # role -> (category, seed)
    demonstration: Demonstration | None = None


@dataclass
class Scene:
    """A task's objects by role, each named in the world by its category."""

    task: str
    objects: dict[str, ProceduralObject]

    def __post_init__(self) -> None:
        names = [o.category for o in self.objects.values()]
        if len(set(names)) != len(names):
            raise ValueError(f"the {self.task} scene needs objects of different categories, got {names}")

    def name(self, role: str) -> str:
        return self.objects[role].category


@cache
def instance(category: str, seed: int) -> ProceduralObject:
    """A procedural instance, built once per process (episodes reuse its mesh and convex pieces)."""
    return make_object(category, seed)


def sample_scene(task: str, level: str, split: str, rng: np.random.Generator,
                 categories: Mapping[str, str] | None = None) -> Scene:
    """Instances for every role of the task, drawn from the level's split. `categories` (role -> category) names
    the category a role must take: its instances in the split where it has some there, else its instance 0 (the
    same draws either way, so naming a role's usual category changes nothing). ValueError for an unknown role or
    category."""
    roles = splits.roles(task)
    named = dict(categories or {})
    unknown = set(named) - set(roles)
    if unknown:
        raise ValueError(f"the {task} task has no role {', '.join(sorted(unknown))}: its roles are {', '.join(roles)}")
    for category in named.values():
        if category not in CATEGORIES:
            raise ValueError(f"unknown category '{category}': choose one of {', '.join(CATEGORIES)}")
    objects = {}
    for role in roles:
        options = splits.choices(task, role, level, split)
        if role in named:
            options = [o for o in options if o[0] == named[role]] or [(named[role], 0)]
        objects[role] = instance(*options[int(rng.integers(len(options)))])
    return Scene(task, objects)


def scene_categories(task: str, plan: Sequence[Mapping[str, Any]]) -> dict[str, str]:
    """The sim scene the instruction names: its last step's actor and object in the task's roles (pour(kettle,
    cup) -> actor kettle, target cup), where the sim has them; a role it does not name takes the level's draw."""
    last = plan[-1]
    named = zip(splits.roles(task), (last["actor"], last["object"]), strict=True)
    return {role: category for role, category in named if category in CATEGORIES}


def place_apart(rng: np.random.Generator, radii: list[float], gap: float = 0.04) -> list[tuple[float, float]]:
    """Random table positions in the workspace whose footprints do not overlap and lie within the arm's reach
    (a handle on the far side of a big vessel in the workspace's far corner is out of it)."""
    for _ in range(1000):
        pts = [(float(rng.uniform(*WORKSPACE_X)), float(rng.uniform(*WORKSPACE_Y))) for _ in radii]
        apart = all(np.hypot(pts[i][0] - pts[j][0], pts[i][1] - pts[j][1]) > radii[i] + radii[j] + gap
                    for i in range(len(pts)) for j in range(i + 1, len(pts)))
        near = all(np.hypot(x - ROBOT_BASE[0], y - ROBOT_BASE[1]) + r <= REACH for (x, y), r in zip(pts, radii,
                                                                                                       strict=True))
        if apart and near:
            return pts
    raise RuntimeError("could not place the objects apart in the workspace")


def footprint_radius(obj: ProceduralObject) -> float:
    return float(np.linalg.norm(obj.mesh.extents[:2]) / 2)


def put_in_success(world: World, name: str, receptacle_name: str, receptacle: ProceduralObject) -> bool:
    """Object `name` released, at rest, and inside the receptacle's volume (over its floor, below its top)."""
    if world.held() is not None or np.linalg.norm(world.velocity(name)) > AT_REST:
        return False
    pos, _ = world.pose(name)
    rec_pos, rec_quat = world.pose(receptacle_name)
    local = Rotation.from_quat(rec_quat).inv().apply(pos - rec_pos)
    mesh = receptacle.mesh
    interior = mesh.vertices[np.unique(mesh.faces[receptacle.labels == "interior"])]
    inside_xy = Delaunay(interior[:, :2]).find_simplex(local[:2]) >= 0
    return bool(inside_xy and interior[:, 2].min() - 0.01 <= local[2] < receptacle.mesh.bounds[1, 2])


CONTAINERS = {"put_in": ("receptacle",), "pour": ("actor", "target"), "water": ("actor", "target")}  # need a cavity


def check_role(task: str, role: str, obj: ProceduralObject) -> None:
    """ValueError, saying why, where `obj` cannot take `role` in `task`: what is poured from, poured into or put in
    must be an open container."""
    if role in CONTAINERS[task]:
        try:
            Cavity.of(obj)
        except ValueError:
            raise ValueError(f"the {task} task's {role} holds liquid or objects, and this {obj.category} has no open "
                             f"cavity") from None


def build_world(scene: Scene, seed: int, rng: np.random.Generator) -> World:
    """The scene's objects at random positions and yaws on the table, liquid in a pouring actor, and the
    gripper at a random start pose."""
    world = World(seed)
    objs = list(scene.objects.values())
    for k, ((x, y), obj) in enumerate(zip(place_apart(rng, [footprint_radius(o) for o in objs]), objs, strict=True)):
        world.add_object(obj.category, obj, (x, y), yaw=float(rng.uniform(-np.pi, np.pi)), mass=0.3 if k == 0 else 1.0,
                         rgba=COLOURS[k % len(COLOURS)])
    start = np.array([rng.uniform(-0.1, 0.15), rng.uniform(-0.2, 0.2), rng.uniform(0.3, 0.45)])
    world.move_to(start)
    if scene.task in ("pour", "water"):
        pour_liquid(world, scene.name("actor"), scene.objects["actor"], PARTICLES)
    world.step(120)
    return world


def subtask_rates(subtasks: list[list[bool]]) -> list[float]:
    """The paper's Sub1-SR and Sub2-SR: Sub2 successes over Sub1 successes."""
    n1 = sum(s[0] for s in subtasks)
    return [round(n1 / max(1, len(subtasks)), 4), round(sum(s[0] and s[1] for s in subtasks) / max(1, n1), 4)]


def succeeded(world: World, scene: Scene, threshold: float = POUR_THRESHOLD) -> bool:
    """The task's success check on the world as it is now."""
    if scene.task == "put_in":
        rec = scene.objects["receptacle"]
        return put_in_success(world, scene.name("object"), rec.category, rec)
    target = scene.objects["target"]
    return fraction_inside(world, target.category, Cavity.of(target)) >= threshold


def shortfall(world: World, scene: Scene, threshold: float = POUR_THRESHOLD) -> str:
    """Why the task's success check fails on the world as it is now, in a line (a failure reason for people)."""
    if scene.task == "put_in":
        obj, rec = scene.name("object"), scene.name("receptacle")
        if world.held() is not None:
            return f"the {obj} is still held"
        if np.linalg.norm(world.velocity(obj)) > AT_REST:
            return f"the {obj} is still moving"
        return f"the {obj} came to rest outside the {rec}"
    target, actor = scene.objects["target"], scene.objects["actor"]
    inside = fraction_inside(world, target.category, Cavity.of(target))
    left = fraction_inside(world, actor.category, Cavity.of(actor))
    return (f"{inside:.0%} of the liquid reached the {target.category} ({threshold:.0%} needed), {left:.0%} stayed in "
            f"the {actor.category}")


def run_episode(task: str, level: str = "pose", seed: int = 0, split: str = "test",
                record: str | Path | None = None, demo: bool = False, threshold: float = POUR_THRESHOLD,
                categories: Mapping[str, str] | None = None, disturb: Disturbance | None = None) -> EpisodeResult:
    """One episode of `task` with the scripted expert: instances drawn from the level's split (`categories` names
    a role's category, as in `sample_scene`), random poses; the same scene as the policy's episode of that seed.
    `record` writes a GIF of it from the sim camera; `demo` keeps a 10 Hz demonstration of it; `disturb` pushes
    the arm off the expert's commands now and then (DART), from its own draws: the scene stays the seed's."""
    if task not in TASKS:
        raise ValueError(f"unknown task '{task}': choose one of {', '.join(TASKS)}")
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    scene = sample_scene(task, level, split, rng, categories)
    with build_world(scene, seed, rng) as world:
        recorder = Recorder().attach(world) if record is not None else None
        demonstration = record_demonstration(world, task) if demo else None
        if disturb is not None:
            disturb.attach(world, seed)
        a, b = (scene.objects[r] for r in splits.roles(task))
        expert = put_in_expert if task == "put_in" else pour_expert
        held = expert(world, a.category, a, b.category, b)
        done = held and succeeded(world, scene, threshold)
        steps, step_seconds = world.steps, world.step_seconds
        if recorder is not None and record is not None:
            recorder.save(record)
    return EpisodeResult(task, level, seed, bool(done), [bool(held), bool(done)], steps,
                         round(time.perf_counter() - t0, 3), round(step_seconds, 3),
                         {role: (o.category, o.seed) for role, o in scene.objects.items()}, demonstration)
