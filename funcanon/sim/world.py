"""A PyBullet world in DIRECT mode: a Franka Panda on a table (top at z = 0), objects from funcanon.objects,
end-effector pose control through PyBullet's IK, a gripper whose grasp becomes a fixed constraint once both
fingers touch the object (as RLBench does), and liquid particles."""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pybullet as pb
import pybullet_data
import trimesh
from scipy.spatial.transform import Rotation, Slerp

from funcanon.objects.families import ProceduralObject
from funcanon.objects.mesh_io import NormalizedMesh
from funcanon.sim import quiet_fd

TIME_STEP = 1.0 / 240.0
SOLVER_ITERATIONS = 15  # contact solver iterations: PyBullet's default 50 costs 1.7x the time, no better here
TABLE_TOP = 0.626  # height of pybullet_data's table top above its base
ROBOT_BASE = (-0.55, 0.0, 0.0)
REACH = 1.5  # m from the arm's base: past a Panda's 0.86 m by a margin, short of where PyBullet's IK never returns
ARM_JOINTS = tuple(range(7))
FINGERS = (9, 10)
TCP_LINK = 11  # panda_grasptarget
HOME = (0.0, -0.6, 0.0, -2.4, 0.0, 1.9, 0.785)
FINGER_OPEN = 0.04
DOWN = Rotation.from_euler("xyz", [np.pi, 0.0, 0.0])  # the gripper pointing down


@dataclass
class Body:
    """An object in the world: its PyBullet id and where it came from."""

    uid: int
    name: str
    category: str | None
    mesh: trimesh.Trimesh  # in the object's own (normalised) frame


def _write_parts_obj(parts: list[trimesh.Trimesh], path: str) -> None:
    """Convex parts as the objects of one OBJ file; PyBullet loads it as one compound of convex hulls."""
    lines, offset = [], 1
    for k, part in enumerate(parts):
        lines.append(f"o part{k}")
        lines.extend(f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in part.vertices)
        lines.extend(f"f {a + offset} {b + offset} {c + offset}" for a, b, c in part.faces)
        offset += len(part.vertices)
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


def convex_pieces(mesh: trimesh.Trimesh, resolution: int = 100_000) -> list[trimesh.Trimesh]:
    """PyBullet's V-HACD convex decomposition of a mesh, for a collision shape (its hull if V-HACD gives none).
    V-HACD writes each piece as an object of one OBJ file; the pieces are its connected components."""
    with tempfile.TemporaryDirectory(prefix="funcanon-vhacd-") as tmp:
        src, out = os.path.join(tmp, "in.obj"), os.path.join(tmp, "out.obj")
        mesh.export(src)
        with quiet_fd(sys.stdout):
            pb.vhacd(src, out, os.path.join(tmp, "vhacd.log"), resolution=resolution)
        loaded = trimesh.load(out, force="mesh", process=False) if os.path.exists(out) else None
    pieces = loaded.split(only_watertight=False) if isinstance(loaded, trimesh.Trimesh) and len(loaded.faces) else []
    return [p.convex_hull for p in pieces if len(p.vertices) >= 4] or [mesh.convex_hull]


class Kinematics:
    """A physics-free twin of the Panda for inverse kinematics: PyBullet's solver seeds from the body's joint
    state, so on a twin it can be re-run from its own answer until it converges, within the joint limits,
    without touching the simulated arm."""

    def __init__(self) -> None:
        self.client = pb.connect(pb.DIRECT)
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
        self.robot = pb.loadURDF("franka_panda/panda.urdf", ROBOT_BASE, useFixedBase=True,
                                 physicsClientId=self.client)
        movable = [j for j in range(pb.getNumJoints(self.robot, physicsClientId=self.client))
                   if pb.getJointInfo(self.robot, j, physicsClientId=self.client)[2] != pb.JOINT_FIXED]
        info = [pb.getJointInfo(self.robot, j, physicsClientId=self.client) for j in movable]
        self.lower = np.array([i[8] for i in info])
        self.upper = np.array([i[9] for i in info])

    def forward(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """TCP position and quaternion for arm joints q."""
        for j, v in zip(ARM_JOINTS, q, strict=True):
            pb.resetJointState(self.robot, j, float(v), physicsClientId=self.client)
        state = pb.getLinkState(self.robot, TCP_LINK, computeForwardKinematics=True, physicsClientId=self.client)
        return np.array(state[4]), np.array(state[5])

    def solve(self, seed: np.ndarray, position: np.ndarray, quat: np.ndarray, rounds: int = 4
              ) -> tuple[np.ndarray, float]:
        """Arm joints reaching the TCP pose, near `seed`; and the remaining position error (m). ValueError for a
        target the arm cannot be near (REACH): PyBullet's IK never returns on one far enough, holding the GIL."""
        position, quat = np.asarray(position, dtype=float), np.asarray(quat, dtype=float)
        if not (np.all(np.isfinite(position)) and np.all(np.isfinite(quat)) and np.linalg.norm(quat) > 1e-9):
            raise ValueError("a TCP target needs a finite position and a non-zero quaternion")
        if np.abs(position - np.array(ROBOT_BASE)).max() > REACH or np.linalg.norm(position - ROBOT_BASE) > REACH:
            shown = ", ".join(f"{x:.4g}" for x in position)
            raise ValueError(f"the TCP target [{shown}] is beyond the arm's reach ({REACH} m from its base): refused "
                             "before the IK")
        q = np.clip(np.asarray(seed, dtype=float), self.lower[:7], self.upper[:7])
        err = np.inf
        for _ in range(rounds):
            self.forward(q)
            rest = np.concatenate([q, [FINGER_OPEN, FINGER_OPEN]])
            sol = pb.calculateInverseKinematics(
                self.robot, TCP_LINK, position.tolist(), quat.tolist(), lowerLimits=self.lower.tolist(),
                upperLimits=self.upper.tolist(), jointRanges=(self.upper - self.lower).tolist(),
                restPoses=rest.tolist(), maxNumIterations=100, residualThreshold=1e-6, physicsClientId=self.client)
            q = np.clip(np.array(sol[:7]), self.lower[:7], self.upper[:7])
            err = float(np.linalg.norm(self.forward(q)[0] - position))
            if err < 5e-4:
                break
        return q, err

    def close(self) -> None:
        if pb.isConnected(self.client):
            pb.disconnect(self.client)


class World:
    """One isolated PyBullet world (its own client), deterministic for a seed."""

    def __init__(self, seed: int = 0, time_step: float = TIME_STEP) -> None:
        self.client = pb.connect(pb.DIRECT)
        self.rng = np.random.default_rng(seed)
        self.time_step = time_step
        self.steps = 0
        self.step_seconds = 0.0  # wall time spent stepping (physics, joint control, grasp checks, observers)
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
        pb.setGravity(0, 0, -9.81, physicsClientId=self.client)
        pb.setTimeStep(time_step, physicsClientId=self.client)
        pb.setPhysicsEngineParameter(deterministicOverlappingPairs=1, numSolverIterations=SOLVER_ITERATIONS,
                                    physicsClientId=self.client)
        self.table = pb.loadURDF("table/table.urdf", [0, 0, -TABLE_TOP], physicsClientId=self.client)
        self.robot = pb.loadURDF("franka_panda/panda.urdf", ROBOT_BASE, useFixedBase=True,
                                 physicsClientId=self.client)
        for j, q in zip(ARM_JOINTS, HOME, strict=True):
            pb.resetJointState(self.robot, j, q, physicsClientId=self.client)
        for f in FINGERS:
            pb.resetJointState(self.robot, f, FINGER_OPEN, physicsClientId=self.client)
            pb.changeDynamics(self.robot, f, lateralFriction=1.5, physicsClientId=self.client)
        self.bodies: dict[str, Body] = {}
        self.particles: list[int] = []
        self.grasp: tuple[int, str] | None = None  # (constraint id, body name)
        self._released: list[int] = []  # bodies let go whose finger collisions are still off
        self._grip: list[float] = [FINGER_OPEN, FINGER_OPEN]  # finger positions where they closed on what is held
        self._arm_target = np.array(HOME)
        self._commanded: np.ndarray | None = None
        self._push: np.ndarray | None = None  # (6): a push off the commanded pose (position, rotation vector)
        self._finger_target = FINGER_OPEN
        self._tmp = tempfile.mkdtemp(prefix="funcanon-sim-")
        self._observers: list[tuple[int, Callable[[World], None]]] = []
        self.kinematics = Kinematics()

    def steps_per_frame(self, hz: float) -> int:
        """Physics steps in one frame at `hz` (at least one): the period of a recorder or a replay at that rate."""
        return max(1, round(1.0 / (hz * self.time_step)))

    def observe(self, callback: Callable[[World], None], every: int) -> None:
        """Call `callback(world)` every `every` physics steps (recorders, demonstration loggers)."""
        self._observers.append((max(1, every), callback))

    def close(self) -> None:
        if pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.kinematics.close()
        shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # objects -------------------------------------------------------------------------------------------
    def add_object(self, name: str, obj: ProceduralObject | NormalizedMesh, position: tuple[float, float],
                   yaw: float = 0.0, mass: float = 0.3,
                   rgba: tuple[float, float, float, float] = (0.8, 0.6, 0.4, 1.0)) -> Body:
        """Place an object on the table at (x, y) turned by `yaw`: visual mesh plus convex collision parts
        (a procedural container keeps its hollow wall pieces; a user's mesh is split by V-HACD)."""
        if name in self.bodies:
            raise ValueError(f"an object named '{name}' is already in the world")
        mesh = obj.mesh
        if isinstance(obj, ProceduralObject):
            hulls = obj.part.convex_meshes()
            category: str | None = obj.category
        else:
            hulls = convex_pieces(mesh)
            category = None
        # one compound collision shape: every convex part an object of one OBJ file, as V-HACD writes them
        collision_file = os.path.join(self._tmp, f"{name}-collision.obj")
        _write_parts_obj(hulls, collision_file)
        shape = pb.createCollisionShape(pb.GEOM_MESH, fileName=collision_file, physicsClientId=self.client)
        visual = pb.createVisualShape(pb.GEOM_MESH, vertices=mesh.vertices.tolist(),
                                      indices=mesh.faces.reshape(-1).tolist(), rgbaColor=list(rgba),
                                      physicsClientId=self.client)
        quat = Rotation.from_euler("z", yaw).as_quat().tolist()
        uid = pb.createMultiBody(baseMass=mass, baseCollisionShapeIndex=shape, baseVisualShapeIndex=visual,
                                 basePosition=[position[0], position[1], 0.001], baseOrientation=quat,
                                 physicsClientId=self.client)
        pb.changeDynamics(uid, -1, lateralFriction=1.0, activationState=pb.ACTIVATION_STATE_ENABLE_SLEEPING,
                          physicsClientId=self.client)
        body = Body(uid, name, category, mesh)
        self.bodies[name] = body
        return body

    def pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """World position and quaternion (x, y, z, w) of an object's frame."""
        pos, quat = pb.getBasePositionAndOrientation(self.bodies[name].uid, physicsClientId=self.client)
        return np.array(pos), np.array(quat)

    def velocity(self, name: str) -> np.ndarray:
        """Linear velocity (m/s) of an object."""
        return np.array(pb.getBaseVelocity(self.bodies[name].uid, physicsClientId=self.client)[0])

    # robot ---------------------------------------------------------------------------------------------
    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The gripper TCP's world position and quaternion (x, y, z, w)."""
        state = pb.getLinkState(self.robot, TCP_LINK, computeForwardKinematics=True, physicsClientId=self.client)
        return np.array(state[4]), np.array(state[5])

    def command_pose(self, position: np.ndarray, quat_xyzw: np.ndarray | None = None) -> float:
        """Set the arm's joint targets to reach a TCP pose (IK on the kinematic twin, seeded with the arm's current
        targets, within the joint limits; the gripper points down by default). Returns the IK's position
        residual in metres: large when the pose is out of reach."""
        position = np.asarray(position, dtype=float)
        if position.shape != (3,) or not np.all(np.isfinite(position)):
            raise ValueError("a pose target needs 3 finite coordinates")
        quat = DOWN.as_quat() if quat_xyzw is None else np.asarray(quat_xyzw, dtype=float)
        if quat.shape != (4,) or not np.all(np.isfinite(quat)) or np.linalg.norm(quat) < 1e-6:
            raise ValueError("a pose target needs a finite, non-zero quaternion (x, y, z, w)")
        quat = quat / np.linalg.norm(quat)
        self._commanded = np.concatenate([position, quat])
        if self._push is not None:  # the arm is sent off the command; the command stays what was asked
            position = position + self._push[:3]
            quat = (Rotation.from_rotvec(self._push[3:]) * Rotation.from_quat(quat)).as_quat()
        self._arm_target, residual = self.kinematics.solve(self._arm_target, position, quat)
        return residual

    def push(self, offset: np.ndarray | None) -> None:
        """Send the arm `offset` (6: metres, then a rotation vector in the world frame about the TCP) off every
        pose commanded from now on, the present one at once, until `push(None)` lets it go: a disturbance while a
        demonstration is recorded (`funcanon.sim.disturbance`). `commanded_pose` stays what was asked."""
        if offset is not None:
            offset = np.asarray(offset, dtype=float)
            if offset.shape != (6,) or not np.all(np.isfinite(offset)):
                raise ValueError("a push needs 6 finite values: a position offset and a rotation vector")
        self._push = offset
        if self._commanded is not None:
            self.command_pose(self._commanded[:3], self._commanded[3:])

    @property
    def pushed(self) -> bool:
        """Whether the arm is being pushed off its commands (`push`)."""
        return self._push is not None

    def commanded_pose(self) -> np.ndarray:
        """The last TCP pose commanded (7: position + quat_xyzw); the present pose before any command."""
        if self._commanded is None:
            return np.concatenate(self.ee_pose())
        return self._commanded.copy()

    def gripper_opening(self) -> float:
        """Distance between the fingers (m)."""
        return float(sum(pb.getJointState(self.robot, f, physicsClientId=self.client)[0] for f in FINGERS))

    def arm_targets(self) -> np.ndarray:
        """The arm's current joint targets (a copy): the seed for planning on the kinematic twin."""
        return self._arm_target.copy()

    @property
    def gripper_closed(self) -> bool:
        """Whether the gripper is commanded closed."""
        return self._finger_target == 0.0

    def command_gripper(self, closed: bool) -> None:
        """Close or open the fingers; opening releases a held object."""
        self._finger_target = 0.0 if closed else FINGER_OPEN
        if not closed and self.grasp is not None:
            pb.removeConstraint(self.grasp[0], physicsClientId=self.client)
            self._released.append(self.bodies[self.grasp[1]].uid)
            self.grasp = None

    def _finger_contacts(self, uid: int, enabled: bool) -> None:
        """Collisions between the fingers and an object: off while the grasp constraint holds it (the fingers
        would only fight the constraint, and their contacts were a third of a pour's contacts), on again once
        the opening fingers have cleared it after release (on while they still overlap it, they would kick it)."""
        for f in FINGERS:
            pb.setCollisionFilterPair(self.robot, uid, f, -1, int(enabled), physicsClientId=self.client)

    def _finger_targets(self) -> list[float]:
        """The fingers' joint targets: where they touched a held object (with their collisions off they would
        close through it), else open or closed as commanded."""
        return self._grip if self.grasp is not None else [self._finger_target] * 2

    def _restore_finger_contacts(self) -> None:
        for uid in list(self._released):
            if not any(pb.getClosestPoints(self.robot, uid, 0.0, f, -1, physicsClientId=self.client) for f in FINGERS):
                self._finger_contacts(uid, True)
                self._released.remove(uid)

    def held(self) -> str | None:
        return None if self.grasp is None else self.grasp[1]

    def _try_grasp(self) -> None:
        """Attach the object both fingers touch, with a fixed constraint at the current relative pose."""
        if self.grasp is not None or self._finger_target > 0.0:
            return
        for name, body in self.bodies.items():
            touching = [bool(pb.getContactPoints(self.robot, body.uid, f, physicsClientId=self.client))
                        for f in FINGERS]
            if all(touching):
                hand_pos, hand_quat = pb.getLinkState(self.robot, TCP_LINK, physicsClientId=self.client)[4:6]
                obj_pos, obj_quat = pb.getBasePositionAndOrientation(body.uid, physicsClientId=self.client)
                inv_pos, inv_quat = pb.invertTransform(hand_pos, hand_quat)
                rel_pos, rel_quat = pb.multiplyTransforms(inv_pos, inv_quat, obj_pos, obj_quat)
                cid = pb.createConstraint(self.robot, TCP_LINK, body.uid, -1, pb.JOINT_FIXED, [0, 0, 0],
                                          rel_pos, [0, 0, 0], rel_quat, physicsClientId=self.client)
                pb.changeConstraint(cid, maxForce=200, physicsClientId=self.client)
                self._grip = [pb.getJointState(self.robot, f, physicsClientId=self.client)[0] for f in FINGERS]
                self._finger_contacts(body.uid, False)
                self.grasp = (cid, name)
                return

    def step(self, n: int = 1) -> None:
        """Advance the physics n steps, driving the joints towards their targets."""
        t0 = time.perf_counter()
        for _ in range(n):
            pb.setJointMotorControlArray(self.robot, list(ARM_JOINTS), pb.POSITION_CONTROL,
                                         targetPositions=self._arm_target.tolist(), forces=[87.0] * 7,
                                         physicsClientId=self.client)
            pb.setJointMotorControlArray(self.robot, list(FINGERS), pb.POSITION_CONTROL,
                                         targetPositions=self._finger_targets(), forces=[40.0] * 2,
                                         physicsClientId=self.client)
            pb.stepSimulation(physicsClientId=self.client)
            self.steps += 1
            self._try_grasp()
            self._restore_finger_contacts()
            for every, callback in self._observers:
                if self.steps % every == 0:
                    callback(self)
        self.step_seconds += time.perf_counter() - t0

    def move_to(self, position: np.ndarray, quat_xyzw: np.ndarray | None = None, tolerance: float = 0.005,
                max_steps: int = 480, speed: float = 0.3) -> bool:
        """Move the TCP along a straight line (orientation slerped) at `speed` m/s, then settle until it is
        within `tolerance` (m) of the target; False if it never got there. A single far IK target would swing
        the arm through joint space instead."""
        target = np.asarray(position, dtype=float)
        start_pos, start_quat = self.ee_pose()
        goal_quat = DOWN.as_quat() if quat_xyzw is None else np.asarray(quat_xyzw, dtype=float)
        slerp = Slerp([0.0, 1.0], Rotation.from_quat([start_quat, goal_quat]))
        per_step = speed * self.time_step * 4
        n = max(1, int(np.ceil(np.linalg.norm(target - start_pos) / per_step)))
        for k in range(1, n + 1):
            u = k / n
            self.command_pose(start_pos + u * (target - start_pos), slerp([u]).as_quat()[0])
            self.step(4)
        for _ in range(max(1, max_steps // 8)):
            if np.linalg.norm(self.ee_pose()[0] - target) < tolerance:
                return True
            self.command_pose(target, goal_quat)
            self.step(8)
        return bool(np.linalg.norm(self.ee_pose()[0] - target) < tolerance)

    # liquid ---------------------------------------------------------------------------------------------
    def fill(self, name: str, n: int, radius: float, center_xy: tuple[float, float], inner_radius: float,
             floor: float = 0.0) -> list[int]:
        """Drop `n` sphere particles into a container: in layers inside a cylinder of `inner_radius` about the
        vertical axis through `center_xy`, from `floor` up (both in the object's frame)."""
        if n < 1 or radius <= 0 or inner_radius <= radius:
            raise ValueError("fill needs n >= 1 particles narrower than the cavity")
        pos, quat = self.pose(name)
        shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=radius, physicsClientId=self.client)
        visual = pb.createVisualShape(pb.GEOM_SPHERE, radius=radius, rgbaColor=[0.2, 0.4, 1.0, 1.0],
                                      physicsClientId=self.client)
        rot = Rotation.from_quat(quat)
        # a square grid of non-overlapping spheres inside the cylinder, layer on layer, slightly jittered
        pitch = 2.2 * radius
        g = np.arange(-inner_radius, inner_radius + 1e-9, pitch)
        gx, gy = np.meshgrid(g, g)
        keep = np.hypot(gx, gy) <= inner_radius - radius
        layer = np.stack([gx[keep], gy[keep]], axis=1)
        layer = layer[np.argsort(np.hypot(layer[:, 0], layer[:, 1]), kind="stable")]  # from the middle out
        if len(layer) == 0:
            raise ValueError("the cavity is too narrow for particles of this radius")
        for k in range(n):
            dx, dy = layer[k % len(layer)] + self.rng.uniform(-0.05, 0.05, 2) * radius
            local = np.array([center_xy[0] + dx, center_xy[1] + dy, floor + radius * (1.1 + 2.2 * (k // len(layer)))])
            uid = pb.createMultiBody(0.002, shape, visual, (pos + rot.apply(local)).tolist(),
                                     physicsClientId=self.client)
            # some friction, so that a stream leaves a tilted rim slowly and lands where it is aimed; particles at
            # rest sleep (a still cup of water costs little) until a moving body touches them
            pb.changeDynamics(uid, -1, lateralFriction=0.3, rollingFriction=0.003, spinningFriction=0.003,
                              activationState=pb.ACTIVATION_STATE_ENABLE_SLEEPING, physicsClientId=self.client)
            self.particles.append(uid)
        return self.particles

    def particle_velocities(self) -> np.ndarray:
        """Particle linear velocities (N x 3, world frame, m/s)."""
        return np.array([pb.getBaseVelocity(uid, physicsClientId=self.client)[0]
                         for uid in self.particles]).reshape(-1, 3)

    def particle_positions(self, frame: str | None = None) -> np.ndarray:
        """Particle centres (N x 3), in world coordinates or in the frame of object `frame`."""
        pts = np.array([pb.getBasePositionAndOrientation(uid, physicsClientId=self.client)[0]
                        for uid in self.particles]).reshape(-1, 3)
        if frame is None:
            return pts
        pos, quat = self.pose(frame)
        return Rotation.from_quat(quat).inv().apply(pts - pos)


def true_pose(world: World, name: str) -> np.ndarray:
    """An object's ground-truth 4x4 pose."""
    pos, quat = world.pose(name)
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(quat).as_matrix()
    m[:3, 3] = pos
    return m
