"""The scripted experts: waypoints planned from ground-truth part labels (the RLBench analogue).

`put_in`: approach above the object, descend, close, lift, carry above the receptacle's free floor, lower,
release, retreat. `pour` and `water`: pinch the handle from above, lift, turn the vessel so that one side of
its rim faces the target, carry it over the target high enough to clear it, lower it to the start, tilt it
sideways about the rim point (the lip stays over the target's opening while the body swings up and away; slowly,
3 s, so that a big vessel's stream leaves slowly and lands where it is aimed), hold, tilt back, retreat. Each
pour plan is checked on the kinematic twin before the arm moves; an expert that finds no reachable plan reports
a failed sub-task instead of trying anyway.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from funcanon.geometry import clearest, principal_heading, wrap
from funcanon.objects.families import ProceduralObject
from funcanon.sim.cavity import Cavity
from funcanon.sim.world import DOWN, ROBOT_BASE, World


def _up(dz: float) -> np.ndarray:
    return np.array([0.0, 0.0, dz])


def world_points(world: World, name: str, local: np.ndarray) -> np.ndarray:
    """Points given in object `name`'s frame, in world coordinates."""
    pos, quat = world.pose(name)
    return Rotation.from_quat(quat).apply(local) + pos


def top_down(world: World, name: str, closing_local: np.ndarray | None) -> Rotation:
    """The gripper pointing down with its fingers closing along a horizontal direction of the object, turned by
    a half turn if that is nearer the direction from the robot's base (the fingers are symmetric). With no
    direction (a round footprint) the hand faces along the direction from the robot's base: the grasp then
    depends on where the object stands, not on its yaw, which nothing on a round object shows."""
    pos, quat = world.pose(name)
    radial = float(np.arctan2(pos[1] - ROBOT_BASE[1], pos[0] - ROBOT_BASE[0]))
    if closing_local is None:
        return Rotation.from_euler("z", radial) * DOWN
    closing = Rotation.from_quat(quat).apply(np.array([closing_local[0], closing_local[1], 0.0]))
    yaw = float(np.arctan2(closing[1], closing[0])) + np.pi / 2  # DOWN closes its fingers along world -y
    yaw = min((yaw, yaw + np.pi), key=lambda a: abs(wrap(a - radial)))
    return Rotation.from_euler("z", radial + wrap(yaw - radial)) * DOWN


SPOUT_REACH = 0.005  # m: liquid gathered this far beyond a spout's bore (two particles) does not run into it
ROUND = 0.9  # a footprint whose minor-to-major variance ratio is above this has no narrowest direction


def closing_direction(obj: ProceduralObject) -> np.ndarray:
    """The object's narrowest horizontal direction (where the fingers close), from its footprint's PCA."""
    xy = obj.mesh.vertices[:, :2] - obj.mesh.vertices[:, :2].mean(axis=0)
    _, vecs = np.linalg.eigh(xy.T @ xy)
    return np.asarray(vecs[:, 0])


def grasp_closing(obj: ProceduralObject) -> np.ndarray | None:
    """Where the fingers close on the object (object frame), or None for a round footprint (any way will do)."""
    return None if principal_heading(obj.mesh.vertices[:, :2])[1] > ROUND else closing_direction(obj)


def grasp_width(obj: ProceduralObject) -> float:
    """Width of the object across the closing direction (m): what the gripper must span."""
    xy = obj.mesh.vertices[:, :2]
    proj = xy @ closing_direction(obj)
    return float(proj.max() - proj.min())


def free_floor_point(receptacle: ProceduralObject, clearance: float) -> np.ndarray:
    """The point of the receptacle's floor farthest from its walls and from any handle arching over it; a
    ValueError when no floor point is `clearance` (m) from them. Surfaces are sampled densely (big flat faces
    have few vertices)."""
    mesh, lab = receptacle.mesh, receptacle.labels
    pts, faces = trimesh.sample.sample_surface(mesh, 20000, seed=0)
    inner, handle = lab[faces] == "interior", lab[faces] == "handle"
    floor_z = float(pts[inner, 2].min())
    up = mesh.face_normals[faces, 2] > 0.5
    floor = pts[inner & up & (pts[:, 2] < floor_z + 0.01)]
    # walls that rise 2 cm above the floor bound the object's footprint (a bowl's gentle curve does not)
    obstacles = pts[(inner & (pts[:, 2] >= floor_z + 0.02)) | handle][:, :2]
    k, d = clearest(floor[:, :2], obstacles)
    best = floor[k]
    if d < clearance:
        raise ValueError(f"a {receptacle.category} has no free floor {clearance:.3f} m from its walls")
    return np.array([best[0], best[1], floor_z])


GRIP_DEPTH_M = 0.03  # how far below its top the fingers grip an object by its body


def grip_height(obj: ProceduralObject) -> float:
    """Where the fingers (the TCP) close on an object gripped by its body, above its base (m): GRIP_DEPTH_M below
    its top, or halfway down a lower object."""
    h = float(obj.mesh.bounds[1, 2])
    return max(h - GRIP_DEPTH_M, 0.5 * h)


def put_in_expert(world: World, a: str, obj: ProceduralObject, b: str, receptacle: ProceduralObject) -> bool:
    """Grasp object `a` and place it in receptacle `b`; returns whether the grasp held (sub-task 1)."""
    h = float(obj.mesh.bounds[1, 2])
    top_b = float(receptacle.mesh.bounds[1, 2])
    centre_local = np.array([*obj.mesh.bounds.mean(axis=0)[:2], 0.0])
    centre = world_points(world, a, centre_local)
    quat = top_down(world, a, grasp_closing(obj)).as_quat()
    grip_z = grip_height(obj)
    world.command_gripper(False)
    world.move_to(centre + _up(h + 0.12), quat, max_steps=720)
    world.move_to(centre + _up(grip_z), quat)
    world.command_gripper(True)
    world.step(90)
    world.move_to(centre + _up(h + top_b + 0.08), quat)
    held = world.held() == a
    spot = free_floor_point(receptacle, 0.5 * float(np.max(obj.mesh.extents[:2])))
    target = world_points(world, b, np.array([spot[0], spot[1], 0.0]))
    carry = target + _up(top_b + h + 0.06)
    world.move_to(carry, quat, max_steps=960)
    world.move_to(target + _up(spot[2] + 0.015 + grip_z), quat)  # the object's base just above the floor
    world.command_gripper(False)
    world.step(120)
    world.move_to(carry, quat)
    world.step(240)
    return held


@dataclass(frozen=True)
class HandleGrasp:
    """Where to pinch a handle from above (object frame) and the handle's direction from the body's axis."""

    point: np.ndarray
    direction: np.ndarray  # unit (x, y)


def handle_grasp(obj: ProceduralObject, clearance: float = 0.012) -> HandleGrasp:
    """The top of the handle's arc at least `clearance` out from the body's wall (room for the fingers)."""
    c, lab = obj.mesh.triangles_center, obj.labels
    handle = c[lab == "handle"]
    if len(handle) == 0:
        raise ValueError(f"a {obj.category} has no handle to pinch")
    axis = np.asarray(obj.axis_xy)
    d = handle[:, :2].mean(axis=0) - axis
    d /= np.linalg.norm(d)
    wall = float(((c[(lab != "handle") & (lab != "spout")][:, :2] - axis) @ d).max())
    out = handle[(handle[:, :2] - axis) @ d > wall + clearance]
    if len(out) == 0:
        raise ValueError(f"the {obj.category}'s handle is too close to its body to pinch")
    top = out[int(np.argmax(out[:, 2]))].copy()
    top[2] -= 0.5 * float(obj.params.get("handle_thickness", 0.0))  # the tube's centre line, not its top
    return HandleGrasp(top, d)


def pour_lips(obj: ProceduralObject, direction: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Where a pour leaves the vessel (object frame) and the tilt axis in the hand's frame for each. A spouted
    vessel pours through its spout's outlet, pitched about the finger axis (the hand's y: the spout faces away
    from the handle). A vessel without one pours over its rim: the two rim points to either side of the
    handle's direction (a sideways roll about it, the hand's x) and the rim point opposite the handle (a pitch)."""
    roll, pitch = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    if obj.outlet is not None:
        return [(obj.outlet, pitch)]
    c, lab = obj.mesh.triangles_center, obj.labels
    rim = c[lab == "rim"]
    rel = rim[:, :2] - np.asarray(obj.axis_xy)
    side = rel @ np.array([-direction[1], direction[0]])
    front = rel @ direction
    return [(rim[int(np.argmax(side))], roll), (rim[int(np.argmin(side))], roll), (rim[int(np.argmin(front))], pitch)]


def lip_spout(obj: ProceduralObject) -> bool:
    """Whether the spout is a pouring lip at the rim (a pitcher's), not one rooted low on the body: the liquid
    leaves over it as over the rim, and the tilt is not held below the rim's."""
    inlet = obj.inlet
    return inlet is not None and float(inlet[2]) > 0.75 * float(obj.mesh.bounds[1, 2])


def _box_points(lo: tuple[float, float, float], hi: tuple[float, float, float], n: int = 3) -> np.ndarray:
    axes = [np.linspace(a, b, n) for a, b in zip(lo, hi, strict=True)]
    return np.stack(np.meshgrid(*axes), axis=-1).reshape(-1, 3)


# the Panda's hand, fingers and wrist as points in the TCP's frame (z is the approach direction): kept off the
# target while pouring
HAND_POINTS = np.vstack([_box_points((-0.01, -0.045, -0.045), (0.01, 0.045, 0.01)),
                         _box_points((-0.03, -0.1, -0.11), (0.03, 0.1, -0.045)),
                         _box_points((-0.05, -0.05, -0.22), (0.05, 0.05, -0.11))])


@dataclass
class PourPlan:
    """A sideways pour: hand orientation when carried, tilt axis and sign, the lip and the obstacles (vessel and
    hand) in the hand's frame, and where the lip goes: over the target's opening at `lip_xy`."""

    carry: Rotation
    axis: np.ndarray
    sign: float
    lip_hand: np.ndarray
    points_hand: np.ndarray
    lip_xy: np.ndarray
    target_xy: np.ndarray
    target_radius: float
    rim_z: float  # world height of the target's rim
    cavity_hand: np.ndarray  # the vessel's inner wall and floor
    tilt: float = 0.0  # rad: how far to tilt, set by `empty_at`
    limit: float = np.pi  # rad: the deepest tilt the pour may go to

    def rotation(self, theta: float) -> Rotation:
        """The hand's orientation at tilt `theta` (rad)."""
        return Rotation.from_rotvec(self.axis * self.sign * theta) * self.carry

    def lip_world(self, theta: float, clearance: float) -> np.ndarray:
        """Where the lip is at tilt `theta`: over `lip_xy`, `clearance` above the target's rim, or higher where the
        vessel or the hand would otherwise come down on the target."""
        r = self.rotation(theta)
        pts = r.apply(self.points_hand) - r.apply(self.lip_hand)  # relative to the lip
        over = np.linalg.norm(pts[:, :2] + self.lip_xy - self.target_xy, axis=1) < self.target_radius + 0.02
        lowest = float(pts[over, 2].min()) if over.any() else 0.0
        return np.array([self.lip_xy[0], self.lip_xy[1], self.rim_z + clearance + max(0.0, -lowest)])

    def hand(self, theta: float, clearance: float) -> tuple[np.ndarray, np.ndarray]:
        """TCP pose at tilt `theta` (rad) that puts the lip at `lip_world`."""
        r = self.rotation(theta)
        return self.lip_world(theta, clearance) - r.apply(self.lip_hand), r.as_quat()

    def above(self, clearance: float, hand_z: float) -> np.ndarray:
        """Where the hand is carried to before the pour: over its start, high enough that the vessel and the hand
        clear the target's rim (and no lower than the hand is, `hand_z`)."""
        start, _ = self.hand(0.0, clearance)
        low = float(self.carry.apply(self.points_hand)[:, 2].min())
        return np.array([start[0], start[1], max(start[2] + 0.03, hand_z, self.rim_z + 0.03 - low)])

    def spout_limit(self, rim_hand: np.ndarray, inlet_hand: np.ndarray, reach: float, limit: float) -> float:
        """The deepest tilt (rad, at most `limit`) that a pour through a spout may go to: tipped further, the
        cavity's lowest point, where the liquid gathers, moves more than `reach` (m) from the spout's inlet (to a
        bulging body's belly), or the rim's lowest point comes down to the inlet (an open top pours over its rim
        as well)."""
        for theta in np.radians(np.arange(30.0, 181.0, 1.0)):
            r = self.rotation(theta)
            inlet = r.apply(inlet_hand)
            cavity = r.apply(self.cavity_hand)
            if float(r.apply(rim_hand)[:, 2].min()) < inlet[2] or \
                    float(np.linalg.norm(cavity[int(np.argmin(cavity[:, 2]))] - inlet)) > reach:
                return float(min(theta, limit))
        return limit

    def empty_at(self, slope_deg: float, limit: float) -> float:
        """The least tilt (rad, at most `limit`) at which every point of the cavity lies above the lip at a slope of
        `slope_deg` or more, measured across the tilt axis: the liquid, however it sits, runs out."""
        slope = np.tan(np.radians(slope_deg))
        across = np.cross(self.axis, [0.0, 0.0, 1.0])
        across /= np.linalg.norm(across)
        for theta in np.radians(np.arange(60.0, 181.0, 2.5)):
            r = self.rotation(theta)
            rel = r.apply(self.cavity_hand) - r.apply(self.lip_hand)
            run = np.abs(rel @ across)
            far = run > 0.01
            if rel[:, 2].min() >= -0.002 and np.all(rel[far, 2] >= slope * run[far]):
                return float(min(theta, limit))
        return limit


def plan_pour(world: World, a: str, actor: ProceduralObject, b: str, target: ProceduralObject,
              grasp: HandleGrasp, clearance: float, lead: float, slope_deg: float = 30.0,
              max_tilt: float = np.radians(160.0)) -> PourPlan | None:
    """The reachable sideways pour needing the least turn of the held vessel, or None. `lead` (a fraction of the
    opening's radius) moves the lip back from the opening's centre: the stream leaves with some speed. The plan
    tilts until the liquid runs out down a slope of `slope_deg` (the particles' friction)."""
    hand_pos, hand_quat = world.ee_pose()
    hand = Rotation.from_quat(hand_quat)
    obj_pos, obj_quat = world.pose(a)
    in_hand = hand.inv() * Rotation.from_quat(obj_quat)
    offset = hand.inv().apply(obj_pos - hand_pos)
    surface = np.vstack([actor.mesh.vertices, trimesh.sample.sample_surface(actor.mesh, 800, seed=0)[0]])
    points = np.vstack([offset + in_hand.apply(surface), HAND_POINTS])  # dense: big faces have few vertices
    cavity = offset + in_hand.apply(actor.mesh.vertices[np.unique(actor.mesh.faces[actor.labels == "interior"])])
    middle = offset + in_hand.apply(np.array([*actor.axis_xy, 0.5 * actor.mesh.bounds[1, 2]]))
    rim = offset + in_hand.apply(actor.mesh.vertices[np.unique(actor.mesh.faces[actor.labels == "rim"])])
    cav = Cavity.of(target)
    centre = world_points(world, b, np.array([*cav.center, 0.0]))
    rim_z = float(world.pose(b)[0][2] + target.mesh.bounds[1, 2])
    radius = float(target.mesh.extents[:2].max()) / 2
    candidates = []
    for lip, tilt_axis in pour_lips(actor, grasp.direction):
        lip_hand = offset + in_hand.apply(lip)
        tilt, limit = None, max_tilt  # the same for every heading: turning about the vertical changes nothing
        outward = (hand * in_hand).apply(np.array([*(lip[:2] - np.asarray(actor.axis_xy)), 0.0]))
        now = float(np.arctan2(outward[1], outward[0]))
        for heading in np.radians(np.arange(-180, 180, 15)):
            turn = wrap(heading - now)
            carry = Rotation.from_euler("z", turn) * hand
            axis = carry.apply(tilt_axis)
            drop = [(Rotation.from_rotvec(axis * s * 0.3) * carry).apply(lip_hand - middle)[2] for s in (1.0, -1.0)]
            sign = 1.0 if drop[0] < drop[1] else -1.0  # the way that takes the lip down
            forward = np.array([np.cos(heading), np.sin(heading)])
            across = np.array([-forward[1], forward[0]])
            for shift in (0.0, -0.4, 0.4):  # the lip off-centre across the stream: room for the hand
                lip_xy = centre[:2] + float(cav.radius[-1]) * (shift * across - lead * forward)
                plan = PourPlan(carry, axis, sign, lip_hand, points, lip_xy, centre[:2], radius, rim_z, cavity)
                if tilt is None:
                    if actor.inlet is not None and not lip_spout(actor):
                        reach = float(actor.params["spout_r0"]) + SPOUT_REACH
                        limit = plan.spout_limit(rim, offset + in_hand.apply(actor.inlet), reach, max_tilt)
                    tilt = plan.empty_at(slope_deg, limit)
                plan.tilt, plan.limit = tilt, limit
                # lowest pour first (the hand and the body kept off the target), then the least turn
                height = max(plan.lip_world(th, clearance)[2] for th in np.linspace(0.6, 1, 3) * plan.tilt)
                candidates.append((round(height, 2), abs(turn) + abs(shift), plan))
    candidates.sort(key=lambda c: (c[0], c[1]))
    for _, _, plan in candidates:
        if _reachable(world, plan, clearance, 3) and _reachable(world, plan, clearance, 24):
            return plan
    return None


def _reachable(world: World, plan: PourPlan, clearance: float, samples: int, tolerance: float = 0.004) -> bool:
    """Whether the kinematic twin follows the pour as the arm will, from where it is over the start to the tilt
    sampled `samples` times, within `tolerance` (m): the solver's answer depends on the path to it."""
    start, start_quat = plan.hand(0.0, clearance)
    q = world.arm_targets()
    for position in (plan.above(clearance, float(world.ee_pose()[0][2])), start + _up(0.03)):
        q, err = world.kinematics.solve(q, position, start_quat)
        if err > tolerance:
            return False
    for theta in np.linspace(0.0, plan.tilt, samples):
        q, err = world.kinematics.solve(q, *plan.hand(float(theta), clearance))
        if err > tolerance:
            return False
    return True


@dataclass
class Stream:
    """The particles as the oracle sees them in one control cycle: positions, velocities, which are in the vessel."""

    positions: np.ndarray
    velocities: np.ndarray
    in_vessel: np.ndarray

    @classmethod
    def observe(cls, world: World, a: str, cavity: Cavity) -> Stream:
        return cls(world.particle_positions(), world.particle_velocities(),
                   cavity.contains(world.particle_positions(frame=a)))

    def falling(self, above_z: float) -> np.ndarray:
        return (self.positions[:, 2] > above_z) & (self.velocities[:, 2] < -0.05)


def _correct_aim(stream: Stream, plan: PourPlan, aimed: np.ndarray, limit: float, gain: float = 0.5) -> None:
    """Watch the stream (the oracle sees the particles): predict where the falling ones cross the target's rim
    height and move the lip against the miss, at most `limit` (m) from where it was first aimed."""
    pts, vel = stream.positions, stream.velocities
    falling = ~stream.in_vessel & stream.falling(plan.rim_z + 0.005)
    if falling.sum() < 2:
        return
    p, v, g = pts[falling], vel[falling], 9.81
    t = (v[:, 2] + np.sqrt(v[:, 2] ** 2 + 2 * g * (p[:, 2] - plan.rim_z))) / g
    miss = (p[:, :2] + v[:, :2] * t[:, None]).mean(axis=0) - plan.target_xy
    shift = plan.lip_xy - gain * miss - aimed
    norm = float(np.linalg.norm(shift))
    plan.lip_xy = aimed + (shift if norm <= limit else shift * limit / norm)


def _settled(stream: Stream, rim_z: float) -> bool:
    """Nothing left to pour: at most one particle in the vessel and none still falling above the rim."""
    return int(stream.in_vessel.sum()) <= 1 and not stream.falling(rim_z).any()


def pour_expert(world: World, a: str, actor: ProceduralObject, b: str, target: ProceduralObject,
                clearance: float = 0.01, lead: float = 0.55, tilt_steps: int = 60,
                max_tilt: float = np.radians(160.0)) -> bool:
    """Pinch vessel `a` by its handle, lift it and pour it into `b` sideways; returns whether the grasp held
    (sub-task 1). Whether the pour succeeded is the task's to judge, from the particles."""
    grasp = handle_grasp(actor)
    point = world_points(world, a, grasp.point)
    quat = top_down(world, a, np.array([-grasp.direction[1], grasp.direction[0]])).as_quat()
    world.command_gripper(False)
    world.move_to(point + _up(0.12), quat, max_steps=720)
    world.move_to(point, quat)
    world.command_gripper(True)
    world.step(90)
    held = world.held() == a
    world.move_to(world.ee_pose()[0] + _up(0.15), quat)
    plan = plan_pour(world, a, actor, b, target, grasp, clearance, lead, max_tilt=max_tilt) if held else None
    if plan is None:
        return held
    tilt = plan.tilt
    start, start_quat = plan.hand(0.0, clearance)
    # carried over the target high enough that the vessel and the hand clear its rim, then lowered to the start
    world.move_to(plan.above(clearance, float(world.ee_pose()[0][2])), start_quat, max_steps=960)
    world.move_to(start + _up(0.03), start_quat)
    world.move_to(start, start_quat)
    # quickly to where the liquid reaches the rim, then slowly: a stream that leaves as soon as the wall passes
    # the horizontal leaves slowly and lands where it is aimed
    brim = min(np.radians(80.0), 0.7 * tilt)
    cavity, aimed = Cavity.of(actor), plan.lip_xy.copy()
    ramp = [*np.linspace(0.0, brim, tilt_steps // 3), *np.linspace(brim, tilt, tilt_steps)]
    theta, still, left, i, held_for = 0.0, 0, len(world.particles), 0, 0
    # past the brim the tilt waits while a stream is falling (as a person pours: the stream stays slow and lands
    # where it is aimed; tipping on through it throws the last of a big can past the pot); then hold while it runs
    # out: 3 s at most, less (after 1 s) once the vessel is empty; where the vessel has not lost a particle for half
    # a second, tip it further (the particles jam in a narrow cavity)
    for _ in range(2 * len(ramp) + 60):
        if i < len(ramp):
            theta = ramp[i]
        world.command_pose(*plan.hand(float(theta), clearance))
        world.step(12)
        stream = Stream.observe(world, a, cavity)
        _correct_aim(stream, plan, aimed, limit=0.6 * plan.target_radius)
        if i < len(ramp):
            flowing = int((~stream.in_vessel & stream.falling(plan.rim_z + 0.005)).sum()) >= 2
            i += 1 if ramp[i] <= brim or not flowing else 0
            continue
        held_for += 1
        if held_for > 60 or (held_for > 20 and _settled(stream, plan.rim_z)):
            break
        inside = int(stream.in_vessel.sum())
        still, left = (still + 1 if inside >= left else 0), min(left, inside)
        if still >= 10:
            theta, still = min(theta + np.radians(8.0), plan.limit), 0
    tilt = theta
    for theta in np.linspace(tilt, 0.0, tilt_steps // 2):
        world.command_pose(*plan.hand(float(theta), clearance + 0.03))
        world.step(8)
    return held
