"""Trajectory transfer between functional frames (the paper's component C).

A demonstration step (one AVO primitive) is expressed as the pose of the actor's frame in the object's frame,
h(t) = O_s(t)^-1 A_s(t), and mapped onto a target actor and object through theirs: A_t(t) = O_t h(t), which is
the paper's tau_t = F_t o F_s^-1 o tau_s ("frame" form). The paper's literal equation tau_t = tau_s + (v_t - v_s)
("translation" form) moves the source trajectory by the difference of the objects' functional points and keeps
its orientations.

Frames per (object, verb, role), in the object's own (body) coordinates:
- `functional`: the aligner's functional frame;
- `geom-only`: the aligner's geom-only frame (principal axes, no recognition) - an ablation;
- `raw`: the mesh's own frame, whose yaw convention is arbitrary - the No-Func-Frame ablation.
A symmetric frame's yaw is free: the target takes the source's heading in the world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from funcanon.align import AlignError, Alignment, align, align_detailed
from funcanon.geometry import heading, matrices, matrix, with_yaw
from funcanon.objects.mesh_io import NormalizedMesh
from funcanon.schemas import GRIPPER

VARIANTS = ("functional", "raw", "geom-only")
FORMS = ("frame", "translation")
APPROACH_RADIUS = 0.1  # m


@dataclass(frozen=True)
class Frame:
    """A frame in its object's body coordinates (4x4) and whether its yaw is free."""

    matrix: np.ndarray
    symmetric: bool = False

    @classmethod
    def identity(cls) -> Frame:
        return cls(np.eye(4))


def object_frame(mesh: trimesh.Trimesh | NormalizedMesh, category: str | None, verb: str, role: str,
                 variant: str) -> Frame:
    """The frame of `mesh` for (verb, role) under a frame variant."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown frame variant '{variant}': choose one of {', '.join(VARIANTS)}")
    if variant == "raw":
        return Frame.identity()
    f = align(mesh, verb, role, category, mode="functional" if variant == "functional" else "geom-only")
    if variant == "functional" and not f.found:
        raise AlignError(f"no part of this {category or 'object'} serves ({verb}, {role})")
    return Frame(matrix(np.asarray(f.pose.position), np.asarray(f.pose.quat_xyzw)), bool(f.symmetric))


def surface_cloud(mesh: trimesh.Trimesh | NormalizedMesh, category: str | None, verb: str, role: str,
                  variant: str, n: int = 1024) -> tuple[np.ndarray, np.ndarray]:
    """`n` points of the aligner's surface sample (the input's coordinates; the same points for every (verb,
    role): the analysis is seeded and kept per mesh) and which of them serve (verb, role). Geom-only frames have
    no recognition, so no functional points; raw frames keep the recognised ones."""
    points, accepted = surface_sample(align_detailed(mesh, verb, role, category), n)
    return points, accepted if variant != "geom-only" else np.zeros(len(points), bool)


def surface_sample(al: Alignment, n: int = 1024) -> tuple[np.ndarray, np.ndarray]:
    """`n` points of an alignment's surface sample, seeded (the input's coordinates), and whether each serves:
    what the policy's cloud is drawn from (the aligner keeps it beside the frame, so the policy need not align)."""
    pick = np.random.default_rng(0).choice(len(al.surface.points), min(n, len(al.surface.points)), replace=False)
    return al.mesh.points_to_input(al.surface.points[pick]), al.accepted[pick]


@dataclass
class StepTrajectory:
    """One demonstration step in its frames: the actor's frame in the object's frame over time, the same in the
    world (for the translation form), the gripper command and the progress through the step."""

    verb: str
    actor: str
    object: str
    relative: np.ndarray  # (T, 4, 4) actor frame in object frame
    actor_world: np.ndarray  # (T, 4, 4) actor frame in the world
    object_world: np.ndarray  # (4, 4) object frame in the world at the step's start
    gripper_closed: np.ndarray  # (T,) bool
    object_symmetric: bool

    @property
    def progress(self) -> np.ndarray:
        return np.linspace(0.0, 1.0, len(self.relative))

    def __len__(self) -> int:
        return len(self.relative)


def as_matrices(poses: np.ndarray) -> np.ndarray:
    """(T, 4, 4) from (T, 4, 4) or (T, 7) position + quat_xyzw rows."""
    poses = np.asarray(poses)
    return poses if poses.ndim == 3 else matrices(poses)


def express(verb: str, actor: str, obj: str, ee: np.ndarray, actor_poses: np.ndarray | None,
            object_poses: np.ndarray, actor_frame: Frame, object_frame_: Frame, gripper_closed: np.ndarray
            ) -> StepTrajectory:
    """A step's trajectory in its frames, from world poses ((T, 7) or (T, 4, 4)) of the end effector, the actor
    (None for the gripper, whose frame is the TCP) and the object."""
    tcp = as_matrices(ee)
    a_world = tcp if actor == GRIPPER or actor_poses is None else as_matrices(actor_poses) @ actor_frame.matrix
    o_world = as_matrices(object_poses) @ object_frame_.matrix
    relative = np.linalg.inv(o_world) @ a_world
    return StepTrajectory(verb, actor, obj, relative, a_world, o_world[0], np.asarray(gripper_closed, bool),
                          object_frame_.symmetric)


def approach_end(step: StepTrajectory, radius: float = APPROACH_RADIUS) -> int:
    """The first frame at which the actor's frame comes within `radius` (m, horizontally) of its closest approach
    to the object's frame: what comes before is free-space motion from wherever the actor was, planned anew,
    not transferred (the paper's sub-trajectories are defined by constraints relative to the object)."""
    d = np.linalg.norm(step.relative[:, :2, 3], axis=1)
    return int(np.argmax(d < d.min() + radius))


def transfer(step: StepTrajectory, object_world: np.ndarray, target_symmetric: bool, form: str = "frame",
             turn: float = 0.0) -> np.ndarray:
    """The actor frame's world trajectory (T, 4, 4) for a target object whose frame is at `object_world`;
    `turn` (rad) about the object's axis where its yaw is free (`free_turns`)."""
    if form not in FORMS:
        raise ValueError(f"unknown transfer form '{form}': choose one of {', '.join(FORMS)}")
    if form == "translation":
        out = step.actor_world.copy()
        out[:, :3, 3] += object_world[:3, 3] - step.object_world[:3, 3]
        return out
    target = object_world
    if target_symmetric and step.object_symmetric:  # yaw free on both sides: keep the source's heading
        target = with_yaw(object_world, heading(step.object_world) + turn)
    return np.asarray(target @ step.relative)


def free_turns(step: StepTrajectory, target_symmetric: bool, form: str = "frame") -> list[float]:
    """The turns about the object's axis a transfer may take, nearest the source's heading first: any, where
    the frames on both sides are symmetric (their yaw is free), else none."""
    if form != "frame" or not (target_symmetric and step.object_symmetric):
        return [0.0]
    return [0.0, *(s * np.radians(d) for d in range(30, 181, 30) for s in (1.0, -1.0) if s > 0 or d < 180)]


def held_poses(ee_command: np.ndarray, ee: np.ndarray, actor_poses: np.ndarray) -> np.ndarray:
    """Where the commands put a held actor (T, 4, 4): each commanded TCP pose through the grasp, measured (TCP in
    the actor's body frame) at the first frame."""
    grasp = np.linalg.inv(as_matrices(actor_poses)[0]) @ as_matrices(ee)[0]
    return np.asarray(as_matrices(ee_command) @ np.linalg.inv(grasp))


def gripper_flips(actor: str) -> list[float]:
    """Turns (rad) of the TCP about its approach axis that leave a grasp the same: a parallel gripper's two."""
    return [0.0, np.pi] if actor == GRIPPER else [0.0]


def flip(tcp: np.ndarray, angle: float) -> np.ndarray:
    """TCP poses (T, 4, 4) turned by `angle` about their own z (the approach axis)."""
    return np.asarray(tcp @ matrix(np.zeros(3), Rotation.from_euler("z", angle).as_quat()))


def end_effector(actor_world: np.ndarray, actor: str, actor_frame: Frame, grasp: np.ndarray | None) -> np.ndarray:
    """TCP targets (T, 4, 4) for an actor frame trajectory: the frame itself for the gripper, else through the
    actor's frame and the grasp (TCP in the actor's body frame, measured when the grasp closed)."""
    if actor == GRIPPER:
        return actor_world
    if grasp is None:
        raise ValueError(f"moving the {actor} needs the grasp transform measured when it was grasped")
    return np.asarray(actor_world @ np.linalg.inv(actor_frame.matrix) @ grasp)


def transfer_step(verb: str, actor: str, actor_poses: np.ndarray, object_pose: np.ndarray,
                  target_object_pose: np.ndarray, frames: tuple[Frame, Frame, Frame, Frame], form: str = "frame"
                  ) -> tuple[np.ndarray, np.ndarray]:
    """One demonstration step onto a target object: the source actor's world poses (its body, or the TCP for the
    gripper; (T, 7) or (T, 4, 4)) while the source object stood at `object_pose`, carried to a target object at
    `target_object_pose`. `frames`: source actor, source object, target actor, target object. Returns the target
    actor's world poses (T, 4, 4; its body, or the TCP) and the relative poses (T, 4, 4) of the actor's frame in
    the object's frame."""
    src_a, src_o, tgt_a, tgt_o = frames
    poses = as_matrices(actor_poses)
    objects = np.repeat(_single(object_pose)[None], len(poses), axis=0)
    st = express(verb, actor, "object", poses, None if actor == GRIPPER else poses, objects, src_a, src_o,
                 np.zeros(len(poses), bool))
    moved = transfer(st, _single(target_object_pose) @ tgt_o.matrix, tgt_o.symmetric, form)
    body = moved if actor == GRIPPER else moved @ np.linalg.inv(tgt_a.matrix)
    return np.asarray(body), st.relative


def _single(pose: np.ndarray) -> np.ndarray:
    """4x4 from one pose given as (7,) position + quat_xyzw or as 4x4."""
    pose = np.asarray(pose, dtype=float)
    return pose if pose.shape == (4, 4) else matrix(pose[:3], pose[3:7])
