"""A point sample of an object's surface with the geometric cues that part recognition reads.

The main cue is morphological: the object's body is what survives an opening of its (slice-filled) volume
by a disc about half the body's thickness; handles, spouts and stems are thinner and fall away. Points far
from the opened body are protrusions; each protrusion attached to the body at two places is a handle (the
gripper can close around it), one attached at one place is a spout.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import open3d as o3d
import trimesh
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from funcanon.align.render import View, raycasting_scene, render_views, tensor, visibility
from funcanon.geometry import principal_heading, yaw_rotation
from funcanon.objects.mesh_io import MeshError

VOXELS = 64  # along the longest side
REFILL = 1.5  # a grid half a voxel over that fills this much more is the one whose walls held
ENDS_APART = 0.5  # of a protrusion's own extent: its contacts with the body this far apart are two places


@dataclass
class Surface:
    """Surface points (normalised object frame) and per-point cues."""

    points: np.ndarray  # (N, 3)
    normals: np.ndarray  # (N, 3)
    faces: np.ndarray  # (N,) index of the mesh face each point lies on
    size: float  # longest extent
    body_top: float  # height of the body's top (protrusions excluded)
    axis_xy: np.ndarray  # (2,) the body's central vertical axis
    protrusion: np.ndarray  # (N,) bool
    component: np.ndarray  # (N,) protrusion component id, -1 on the body
    component_kind: dict[int, str]  # component id -> "handle" | "spout"
    facing_axis: np.ndarray  # (N,) > 0 when the normal faces the central axis (inner walls)
    enclosed: np.ndarray  # (N,) fraction of 8 horizontal rays that hit the object (walls all around)
    covered: np.ndarray  # (N,) bool: a ray straight up hits the object (shelves)
    visible: np.ndarray  # (N, K) bool: seen in view k
    views: list[View] = field(repr=False, default_factory=list)
    thickest: float = 0.0  # m: the largest radius inscribed in a horizontal slice of the filled volume
    standoff: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N,) m from the body (0 on it)

    @property
    def height(self) -> float:
        return max(self.body_top, 1e-9)


def _sample(mesh: trimesh.Trimesh, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    logging.getLogger("trimesh").setLevel(logging.ERROR)  # "only got k/n samples" is expected here
    points, faces = trimesh.sample.sample_surface_even(mesh, n, seed=seed)
    if len(points) < n // 2:  # even sampling can reject too much on tiny meshes
        points, faces = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(points), np.asarray(faces)


def _solid_grid(mesh: trimesh.Trimesh, pitch: float, margin: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Occupancy grid: the surface voxels, every horizontal slice's enclosed area filled."""
    lo = mesh.bounds[0] - margin * pitch
    hi = mesh.bounds[1] + 2 * pitch
    om = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(mesh.vertices), o3d.utility.Vector3iVector(mesh.faces))
    vg = o3d.geometry.VoxelGrid.create_from_triangle_mesh_within_bounds(om, pitch, lo, hi)
    shape = np.ceil((hi - lo) / pitch).astype(int) + 1
    grid = np.zeros(shape, dtype=bool)
    idx = np.array([v.grid_index for v in vg.get_voxels()], dtype=int).reshape(-1, 3)
    idx = np.clip(idx, 0, shape - 1)
    grid[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    for k in range(shape[2]):
        grid[:, :, k] = ndimage.binary_fill_holes(grid[:, :, k])
    return grid, lo


def _body(grid: np.ndarray, pitch: float) -> tuple[np.ndarray, float, float]:
    """Open every slice with a disc of half the body's largest inscribed radius; returns body grid, the disc's
    radius and the largest inscribed radius (m)."""
    sampling = (1.0, 1.0, 1e6)  # 2-D distances within each horizontal slice
    inside = ndimage.distance_transform_edt(grid, sampling=sampling)
    rho = max(0.5 * float(inside.max()), 2.0)
    eroded = inside > rho
    body = ndimage.distance_transform_edt(~eroded, sampling=sampling) <= rho
    body &= grid
    return body, rho * pitch, float(inside.max()) * pitch


def _graph(points: np.ndarray, radius: float) -> np.ndarray:
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    return pairs.reshape(-1, 2)


def _components(mask: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """Connected components of the points in `mask` over the neighbour graph; -1 outside the mask."""
    n = len(mask)
    keep = mask[pairs[:, 0]] & mask[pairs[:, 1]]
    p = pairs[keep]
    adj = coo_matrix((np.ones(len(p)), (p[:, 0], p[:, 1])), shape=(n, n))
    _, labels = connected_components(adj, directed=False)
    out = np.where(mask, labels, -1)
    return out


def _attachments(comp: np.ndarray, cid: int, protrusion: np.ndarray, pairs: np.ndarray, points: np.ndarray,
                 size: float) -> int:
    """How many separate places component `cid` touches the body: a handle's two ends are two; a stem's or a
    cap's ring of contact is one."""
    in_c = comp == cid
    touch = (in_c[pairs[:, 0]] & ~protrusion[pairs[:, 1]]) | (in_c[pairs[:, 1]] & ~protrusion[pairs[:, 0]])
    ends = np.unique(np.where(in_c[pairs[touch, 0]], pairs[touch, 0], pairs[touch, 1]))
    if len(ends) < 3:
        return 0 if len(ends) == 0 else 1
    sub = _graph(points[ends], 0.08 * size)
    mask = np.ones(len(ends), dtype=bool)
    labels = _components(mask, sub)
    counts = np.bincount(labels)
    big = [k for k in range(len(counts)) if counts[k] >= max(3, 0.1 * len(ends))]
    centres = np.array([points[ends[labels == k]].mean(axis=0) for k in big]).reshape(-1, 3)
    if len(centres) < 2:
        return len(centres)
    spread = np.linalg.norm(centres[:, None] - centres[None], axis=-1).max()
    extent = float(np.ptp(points[in_c], axis=0).max())
    # two places far apart for the object, or for the piece itself (a teacup's small handle); a stem's or a spout's
    # ring of contact is one place
    return len(centres) if spread >= min(0.2 * size, ENDS_APART * extent) else 1


def canonical_yaw(mesh: trimesh.Trimesh) -> float:
    """The heading of the footprint's major principal axis (area-weighted, signed by the third moment).

    The analysis runs with the mesh turned by minus this angle, so that its voxel grid and camera ring do not
    depend on the yaw convention of the file: the cues of a turned object turn with it.
    """
    return principal_heading(mesh.triangles_center[:, :2], mesh.area_faces)[0]


def _turn(views: list[View], rot: np.ndarray) -> list[View]:
    """Views rendered in the turned frame, expressed in the original one."""
    r4 = np.eye(4)
    r4[:3, :3] = rot
    out = []
    for v in views:
        out.append(View(rot @ v.eye, v.intrinsic, v.extrinsic @ np.linalg.inv(r4), v.depth, v.normals @ rot.T,
                        v.triangle, v.rgb))
    return out


def analyse(mesh: trimesh.Trimesh, n_points: int = 3000, seed: int = 0, view_size: int = 128) -> Surface:
    """Sample the surface and compute every cue (normalised frame: base at z = 0, z up).

    Computed with the mesh turned to its canonical yaw (`canonical_yaw`), reported in the mesh's own frame.
    """
    rot = yaw_rotation(canonical_yaw(mesh))  # canonical -> mesh frame
    turned = mesh.copy()
    m4 = np.eye(4)
    m4[:3, :3] = rot.T
    turned.apply_transform(m4)
    surf = _analyse(turned, n_points, seed, view_size)
    surf.points = surf.points @ rot.T
    surf.normals = surf.normals @ rot.T
    surf.axis_xy = rot[:2, :2] @ surf.axis_xy
    surf.views = _turn(surf.views, rot)
    return surf


def _analyse(mesh: trimesh.Trimesh, n_points: int, seed: int, view_size: int) -> Surface:
    points, faces = _sample(mesh, n_points, seed)
    normals = mesh.face_normals[faces]
    size = float(mesh.extents.max())
    pitch = size / VOXELS
    grid, origin = _solid_grid(mesh, pitch)
    shifted = _solid_grid(mesh, pitch, margin=2.5)  # faces on the voxel planes (a box turned square) leave gaps
    if shifted[0].sum() > REFILL * grid.sum():  # that the slices' fill runs out through: half a voxel over holds
        grid, origin = shifted
    body, rho, thickest = _body(grid, pitch)
    if not body.any():
        body = grid
    dist_body = ndimage.distance_transform_edt(~body) * pitch
    vox = np.clip(np.floor((points - origin) / pitch).astype(int), 0, np.array(grid.shape) - 1)
    depth = dist_body[vox[:, 0], vox[:, 1], vox[:, 2]] / max(rho, 1e-9)

    spacing = np.sqrt(mesh.area / len(points))
    pairs = _graph(points, 2.5 * spacing)
    low = depth * rho > 1.5 * pitch
    comp = _components(low, pairs)
    seeds = set(np.unique(comp[(depth > 0.5) & (comp >= 0)]).tolist())
    min_pts = max(5, int(0.005 * len(points)))
    keep = [c for c in seeds if np.sum(comp == c) >= min_pts]
    protrusion = np.isin(comp, keep)
    comp = np.where(protrusion, comp, -1)
    kinds = {int(c): ("handle" if _attachments(comp, c, protrusion, pairs, points, size) >= 2 else "spout")
             for c in keep}

    bz = np.nonzero(body.any(axis=(0, 1)))[0]
    bxy = np.nonzero(body.any(axis=2))
    # robust to vertex noise: the top of the body is a high percentile, not the single highest point
    body_top = float(np.percentile(points[~protrusion, 2], 99.5)) if (~protrusion).any() else float(mesh.bounds[1, 2])
    axis_xy = origin[:2] + pitch * (np.array([bxy[0].min() + bxy[0].max(), bxy[1].min() + bxy[1].max()]) / 2 + 0.5) \
        if len(bz) else np.zeros(2)

    radial = points[:, :2] - axis_xy
    rn = np.linalg.norm(radial, axis=1, keepdims=True)
    radial = np.where(rn > 1e-9, radial / np.maximum(rn, 1e-9), 0.0)
    facing = -np.sum(normals[:, :2] * radial, axis=1)

    scene = raycasting_scene(mesh)
    origins = points + normals * 1e-4 * size
    up = np.hstack([origins, np.tile([0.0, 0.0, 1.0], (len(points), 1))])
    angles = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    dirs = np.stack([np.cos(angles), np.sin(angles), np.zeros(8)], axis=1)
    lifted = origins + np.array([0.0, 0.0, 1e-3 * size])
    side = np.hstack([np.repeat(lifted, 8, axis=0), np.tile(dirs, (len(points), 1))])
    hits = scene.cast_rays(tensor(np.vstack([up, side]).astype(np.float32)))["t_hit"].numpy()
    covered = np.isfinite(hits[: len(points)])
    enclosed = (hits[len(points):].reshape(len(points), 8) < size).mean(axis=1)

    views = render_views(mesh, scene, size=view_size)
    visible = visibility(origins, views, tolerance=max(0.002, 0.01 * size))
    return Surface(points, normals, faces, size, body_top, axis_xy, protrusion, comp, kinds, facing, enclosed,
                   covered, visible, views, thickest, depth * rho)


FLAT = 0.01  # of the longest side: a mesh lower than this stands up from nothing
THIN = 3  # voxels: a mesh whose filled slices are nowhere thicker than this encloses nothing


def usable(s: Surface) -> None:
    """Raise MeshError where the mesh cannot be recognised: it encloses no volume (loose lines, a sheet seen edge
    on) or nothing on it stands up from its base (a sheet lying flat, or a file whose up axis is not z)."""
    if s.body_top < FLAT * s.size:
        raise MeshError(f"nothing on this mesh stands up: {s.body_top * 1000:.1f} mm high for {s.size * 1000:.0f} mm "
                        "long; if the file is Y-up, give up=y (--up y)")
    if s.thickest < THIN * s.size / VOXELS:
        raise MeshError(f"the mesh encloses no volume to speak of: nowhere thicker than "
                        f"{2 * s.thickest * 1000:.1f} mm across at {s.size * 1000:.0f} mm long (lines, or a torn "
                        "surface?)")
