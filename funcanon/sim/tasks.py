"""Tasks of the sim benchmark and their scripted expert (issue 4, in progress: `put_in` at pose level).

The expert plans waypoints from ground-truth part labels (the RLBench analogue): approach above, descend,
close, lift, carry above the receptacle's interior, lower, release, retreat.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from funcanon.demo import Demonstration
from funcanon.objects import make_object
from funcanon.objects.families import ProceduralObject
from funcanon.sim.camera import Recorder
from funcanon.sim.recording import record_demonstration
from funcanon.sim.world import DOWN, ROBOT_BASE, World

WORKSPACE_X = (-0.15, 0.2)
WORKSPACE_Y = (-0.3, 0.3)
# base instances (pose level): a can narrow enough for the Panda's 8 cm opening, a bowl wide enough to take it
BASE = {"put_in": {"object": ("can", 26), "receptacle": ("bowl", 6)}}


@dataclass
class EpisodeResult:
    task: str
    level: str
    seed: int
    success: bool
    subtask_success: list[bool]
    sim_steps: int
    seconds: float
    demonstration: Demonstration | None = None


def _place_apart(rng: np.random.Generator, radii: list[float], gap: float = 0.04) -> list[tuple[float, float]]:
    """Random table positions in the workspace whose footprints do not overlap."""
    for _ in range(1000):
        pts = [(float(rng.uniform(*WORKSPACE_X)), float(rng.uniform(*WORKSPACE_Y))) for _ in radii]
        ok = all(np.hypot(pts[i][0] - pts[j][0], pts[i][1] - pts[j][1]) > radii[i] + radii[j] + gap
                 for i in range(len(pts)) for j in range(i + 1, len(pts)))
        if ok:
            return pts
    raise RuntimeError("could not place the objects apart in the workspace")


def _up(dz: float) -> np.ndarray:
    return np.array([0.0, 0.0, dz])


def _footprint_radius(obj: ProceduralObject) -> float:
    return float(np.linalg.norm(obj.mesh.extents[:2]) / 2)


def _world_points(world: World, name: str, local: np.ndarray) -> np.ndarray:
    pos, quat = world.pose(name)
    return Rotation.from_quat(quat).apply(local) + pos


def _grasp_yaw(world: World, name: str) -> np.ndarray:
    """Gripper orientation: pointing down, turned to the object's yaw modulo a half turn (the fingers are
    symmetric), whichever is nearest the direction from the robot's base: no wrist spin on the way down."""
    pos, quat = world.pose(name)
    radial = float(np.arctan2(pos[1] - ROBOT_BASE[1], pos[0] - ROBOT_BASE[0]))
    yaw = float(Rotation.from_quat(quat).as_euler("xyz")[2])
    yaw = min((yaw + k * np.pi for k in range(-3, 4)), key=lambda a: abs(np.angle(np.exp(1j * (a - radial)))))
    yaw = radial + float(np.angle(np.exp(1j * (yaw - radial))))
    return (Rotation.from_euler("z", yaw) * DOWN).as_quat()


def put_in_expert(world: World, obj: ProceduralObject, receptacle: ProceduralObject) -> list[bool]:
    """Grasp `object` and place it in `receptacle`; returns [grasp succeeded, placed inside]."""
    h = float(obj.mesh.bounds[1, 2])
    top_b = float(receptacle.mesh.bounds[1, 2])
    a, b = obj.category, receptacle.category  # objects are named by their category in the scene
    centre = _world_points(world, a, np.array([0.0, 0.0, 0.0]))
    quat = _grasp_yaw(world, a)
    grip_z = max(h - 0.03, 0.5 * h)
    world.command_gripper(False)
    world.move_to(centre + _up(h + 0.12), quat, max_steps=720)
    world.move_to(centre + _up(grip_z), quat)
    world.command_gripper(True)
    world.step(90)
    world.move_to(centre + _up(h + top_b + 0.08), quat)
    sub1 = world.held() == a
    interior = receptacle.mesh.triangles_center[receptacle.labels == "interior"]
    target = _world_points(world, b, np.array([*interior[:, :2].mean(axis=0), 0.0]))
    carry = target + _up(top_b + h + 0.06)
    world.move_to(carry, quat, max_steps=960)
    floor = float(interior[:, 2].min())  # lower until the object's base is just above the receptacle's floor
    world.move_to(target + _up(floor + 0.015 + grip_z), quat)
    world.command_gripper(False)
    world.step(120)
    world.move_to(carry, quat)
    world.step(240)
    return [sub1, sub1 and put_in_success(world, a, receptacle)]


def put_in_success(world: World, name: str, receptacle: ProceduralObject) -> bool:
    """Object `name` released and inside the receptacle's volume."""
    if world.held() is not None:
        return False
    pos, _ = world.pose(name)
    rec_pos, rec_quat = world.pose(receptacle.category)
    local = Rotation.from_quat(rec_quat).inv().apply(pos - rec_pos)
    interior = receptacle.mesh.triangles_center[receptacle.labels == "interior"]
    r_in = float(np.max(np.linalg.norm(interior[:, :2] - interior[:, :2].mean(axis=0), axis=1)))
    inside = np.linalg.norm(local[:2] - interior[:, :2].mean(axis=0)) < r_in and local[2] < receptacle.mesh.bounds[1, 2]
    return bool(inside)


def run_put_in(seed: int, level: str = "pose", record: str | Path | None = None, demo: bool = False
               ) -> EpisodeResult:
    """One put_in episode with the expert, at pose level (base instances, random poses); `record` writes a GIF
    of it from the sim camera, `demo` keeps a 10 Hz demonstration of it."""
    if level != "pose":
        raise ValueError(f"put_in at level '{level}' is not built yet (only 'pose')")
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    obj = make_object(*BASE["put_in"]["object"])
    rec = make_object(*BASE["put_in"]["receptacle"])
    with World(seed) as world:
        (xa, ya), (xb, yb) = _place_apart(rng, [_footprint_radius(obj), _footprint_radius(rec)])
        world.add_object(obj.category, obj, (xa, ya), yaw=float(rng.uniform(-np.pi, np.pi)), mass=0.2,
                         rgba=(0.85, 0.2, 0.15, 1.0))
        world.add_object(rec.category, rec, (xb, yb), yaw=float(rng.uniform(-np.pi, np.pi)), mass=1.0,
                         rgba=(0.25, 0.45, 0.85, 1.0))
        start = np.array([rng.uniform(-0.1, 0.15), rng.uniform(-0.2, 0.2), rng.uniform(0.3, 0.45)])
        world.move_to(start)
        world.step(60)
        recorder = Recorder().attach(world) if record is not None else None
        demonstration = record_demonstration(world, "put_in") if demo else None
        subs = put_in_expert(world, obj, rec)
        steps = world.steps
        if recorder is not None and record is not None:
            recorder.save(record)
    return EpisodeResult("put_in", level, seed, all(subs), subs, steps, round(time.perf_counter() - t0, 3),
                         demonstration)
