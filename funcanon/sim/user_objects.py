"""A user's mesh made ready for the sim's tasks. A user's file has no part labels, so what the sim needs from
them is found from the geometry: the cavity of an open container by casting rays (open3d) down through its
opening and out from its axis, the faces lining it labelled "interior", and the collision shape: a container's
wall as thin prisms along its surface (a scan, or a modelled wall without thickness, holds liquid as it is), a
solid object's convex pieces by V-HACD. A container's mesh closed across its top (scanners fill openings) is
opened there. The policy never sees these labels; they serve the liquid, the success checks and the collision
shape."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d
import trimesh

from funcanon.objects.families import CATEGORIES, ProceduralObject
from funcanon.objects.mesh_io import MeshError, load_mesh
from funcanon.objects.shapes import Part
from funcanon.sim.world import convex_pieces

MAX_EXTENT_M = 1.5  # a table-top object; a larger one is almost surely in millimetres
GRID = 32  # rays per side of the downward grid that looks for the opening
DIRECTIONS = 24  # horizontal rays per height that measure the cavity's radius
LEVELS = 12  # heights at which the radius is measured
CONTAINERS = ("mug", "cup", "teacup", "pitcher", "kettle", "teapot", "watering can", "bowl", "plant pot", "basket")
CAP_BAND = 0.15  # a closed container's top cap: faces seen from above within this fraction of its height of the top
SHELL_FACES = 1500  # a container's surface is simplified to about this many faces for its collision wall
SHELL_THICKNESS = 0.003  # m: the wall's prisms, across the surface


def _scene(mesh: trimesh.Trimesh) -> o3d.t.geometry.RaycastingScene:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor.from_numpy(np.ascontiguousarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor.from_numpy(np.ascontiguousarray(mesh.faces, np.uint32)))
    return scene


def _cast(scene: o3d.t.geometry.RaycastingScene, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    rays = np.hstack([origins, directions]).astype(np.float32)
    return scene.cast_rays(o3d.core.Tensor.from_numpy(rays))["t_hit"].numpy().astype(float)


def _wall_distance(scene: o3d.t.geometry.RaycastingScene, points: np.ndarray) -> np.ndarray:
    """For each point, the distance to the nearest wall along DIRECTIONS horizontal rays (inf where one
    escapes: such a point is not enclosed)."""
    ang = np.linspace(0, 2 * np.pi, DIRECTIONS, endpoint=False)
    dirs = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=1)
    t = _cast(scene, np.repeat(points, DIRECTIONS, axis=0), np.tile(dirs, (len(points), 1)))
    return t.reshape(len(points), DIRECTIONS)


def find_cavity(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The open cavity of a mesh (normalised frame, base at z = 0): its axis (x, y), and heights with the inner
    radius at each, or None for a solid object. A column belongs to the cavity where a ray from above reaches
    deep into the object and, half-way down, walls surround it on every side."""
    scene = _scene(mesh)
    (x0, y0, _), (x1, y1, top) = mesh.bounds
    gx, gy = np.meshgrid(np.linspace(x0, x1, GRID), np.linspace(y0, y1, GRID))
    xy = np.stack([gx.ravel(), gy.ravel()], axis=1)
    down = _cast(scene, np.hstack([xy, np.full((len(xy), 1), top + 0.01)]), np.tile([0.0, 0.0, -1.0], (len(xy), 1)))
    hit_z = top + 0.01 - down
    deep = np.isfinite(down) & (hit_z < top - max(0.2 * top, 0.01))
    if not deep.any():
        return None
    mid = np.hstack([xy[deep], ((hit_z[deep] + top) / 2)[:, None]])
    enclosed = np.isfinite(_wall_distance(scene, mid)).all(axis=1)
    if enclosed.sum() < 3:
        return None
    cols, floors = xy[deep][enclosed], hit_z[deep][enclosed]
    center = cols.mean(axis=0)
    near = np.linalg.norm(cols - center, axis=1) <= np.median(np.linalg.norm(cols - center, axis=1))
    floor = float(np.median(floors[near]))
    zs = np.linspace(floor + 0.003, top - 0.003, LEVELS)
    dist = _wall_distance(scene, np.hstack([np.tile(center, (LEVELS, 1)), zs[:, None]]))
    radius = np.array([float(d[np.isfinite(d)].min()) if np.isfinite(d).any() else np.nan for d in dist])
    keep = np.isfinite(radius)
    if keep.sum() < 2:
        return None
    return center, np.concatenate([[floor], zs[keep]]), np.concatenate([[radius[keep][0]], radius[keep]])


def interior_faces(mesh: trimesh.Trimesh, center: np.ndarray, z: np.ndarray, radius: np.ndarray,
                   margin: float = 0.0015) -> np.ndarray:
    """Faces whose centroid lies in the cavity, up to `margin` m into its wall or floor: the inner wall and floor
    (not the outer wall or the base, which lie a wall's thickness further out)."""
    c = mesh.triangles_center
    r = np.linalg.norm(c[:, :2] - center, axis=1)
    return (c[:, 2] >= z[0] - margin) & (c[:, 2] <= z[-1]) & (r <= np.interp(c[:, 2], z, radius) + margin)


def top_cap(mesh: trimesh.Trimesh) -> np.ndarray:
    """The faces a downward ray meets first over the middle of the footprint, within CAP_BAND of the top: a
    membrane across a container's opening (or a lid). A mask over the faces."""
    scene = _scene(mesh)
    (x0, y0, _), (x1, y1, top) = mesh.bounds
    centre, half = np.array([(x0 + x1) / 2, (y0 + y1) / 2]), 0.4 * np.array([x1 - x0, y1 - y0])
    gx, gy = np.meshgrid(*(np.linspace(c - h, c + h, GRID) for c, h in zip(centre, half, strict=True)))
    xy = np.stack([gx.ravel(), gy.ravel()], axis=1)
    rays = np.hstack([xy, np.full((len(xy), 1), top + 0.01), np.tile([0.0, 0.0, -1.0], (len(xy), 1))])
    hit = scene.cast_rays(o3d.core.Tensor.from_numpy(rays.astype(np.float32)))
    t, ids = hit["t_hit"].numpy(), hit["primitive_ids"].numpy()
    first = np.isfinite(t) & (top + 0.01 - t > top - CAP_BAND * float(mesh.extents[2]))
    cap = np.zeros(len(mesh.faces), dtype=bool)
    cap[ids[first].astype(np.int64)] = True
    # the cap's faces between the rays: upward-facing, as high, and touching the faces the rays met
    up = (mesh.face_normals[:, 2] > 0.3) & (mesh.triangles_center[:, 2] > top - CAP_BAND * float(mesh.extents[2]))
    for _ in range(3):
        touching = np.zeros(len(mesh.faces), dtype=bool)
        pairs = mesh.face_adjacency
        touching[pairs[cap[pairs[:, 0]], 1]] = True
        touching[pairs[cap[pairs[:, 1]], 0]] = True
        cap |= touching & up
    return cap


def opened(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The mesh without its top cap (a container's opening, closed over by the scan or the model)."""
    cap = top_cap(mesh)
    out = mesh.copy()
    out.update_faces(~cap)
    out.remove_unreferenced_vertices()
    return out


def shell_pieces(mesh: trimesh.Trimesh, thickness: float = SHELL_THICKNESS, faces: int = SHELL_FACES
                 ) -> list[np.ndarray]:
    """A container's wall for the physics: each face of its surface (simplified to about `faces`) a prism
    `thickness` across it. V-HACD fills a cavity whose surface has no thickness, or one it takes for closed."""
    simple = mesh
    if len(mesh.faces) > faces:
        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(mesh.vertices),
                                      o3d.utility.Vector3iVector(mesh.faces))
        m = m.simplify_quadric_decimation(target_number_of_triangles=faces)
        simple = trimesh.Trimesh(np.asarray(m.vertices), np.asarray(m.triangles), process=True)
    tri = simple.triangles
    normals = simple.face_normals
    keep = simple.area_faces > 1e-8
    half = 0.5 * thickness * normals[keep][:, None, :]
    return [np.vstack([t + h, t - h]) for t, h in zip(tri[keep], half, strict=True)]


def user_object(path: str | Path, category: str) -> ProceduralObject:
    """Load a user's mesh (metres, z up) as a sim object of `category`: cavity found by ray casting (a container
    closed across its top is opened there first), the faces lining it labelled "interior", a collision wall of
    thin prisms along a container's surface, convex pieces by V-HACD for a solid. Raises MeshError (unusable
    file, wrong units) or ValueError (unknown category)."""
    if category not in CATEGORIES:
        raise ValueError(f"unknown category '{category}': choose one of {', '.join(CATEGORIES)}")
    nm = load_mesh(path)
    mesh = nm.mesh
    if float(mesh.extents.max()) > MAX_EXTENT_M:
        raise MeshError(f"{nm.name} is {mesh.extents.max():.1f} units across: meshes are in metres "
                        f"(scale a millimetre file by 0.001)")
    cavity = find_cavity(mesh)
    if cavity is None and category in CONTAINERS:
        candidate = opened(mesh)
        cavity = find_cavity(candidate) if len(candidate.faces) < len(mesh.faces) else None
        mesh = candidate if cavity is not None else mesh
    labels = np.full(len(mesh.faces), "body", dtype=object)
    axis = np.zeros(2)
    if cavity is not None:
        axis = cavity[0]
        labels[interior_faces(mesh, *cavity)] = "interior"
    pieces = shell_pieces(mesh) if cavity is not None else [np.asarray(h.vertices) for h in convex_pieces(mesh)]
    part = Part(mesh, labels.astype(str), pieces)
    return ProceduralObject(category, -1, {"file": nm.name, "sha256": nm.sha256}, 0.0,
                            (float(axis[0]), float(axis[1])), part)
