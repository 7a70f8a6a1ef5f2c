"""A user's mesh made ready for the sim's tasks. A user's file has no part labels, so what the sim needs from
them is found from the geometry: the cavity of an open container by casting rays (open3d) down through its
opening and out from its axis, the faces lining it labelled "interior", and convex collision pieces by V-HACD.
The policy never sees these labels; they serve the liquid, the success checks and the collision shape."""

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


def user_object(path: str | Path, category: str) -> ProceduralObject:
    """Load a user's mesh (metres, z up) as a sim object of `category`: cavity found by ray casting, the faces
    lining it labelled "interior", convex collision pieces by V-HACD. Raises MeshError (unusable file, wrong
    units) or ValueError (unknown category)."""
    if category not in CATEGORIES:
        raise ValueError(f"unknown category '{category}': choose one of {', '.join(CATEGORIES)}")
    nm = load_mesh(path)
    mesh = nm.mesh
    if float(mesh.extents.max()) > MAX_EXTENT_M:
        raise MeshError(f"{nm.name} is {mesh.extents.max():.1f} units across: meshes are in metres "
                        f"(scale a millimetre file by 0.001)")
    labels = np.full(len(mesh.faces), "body", dtype=object)
    cavity = find_cavity(mesh)
    axis = np.zeros(2)
    if cavity is not None:
        axis = cavity[0]
        labels[interior_faces(mesh, *cavity)] = "interior"
    part = Part(mesh, labels.astype(str), [h.vertices for h in convex_pieces(mesh)])
    return ProceduralObject(category, -1, {"file": nm.name, "sha256": nm.sha256}, 0.0,
                            (float(axis[0]), float(axis[1])), part)
