"""Headless RGB-D views of a mesh on the CPU (open3d's RaycastingScene): depth, normals, a shaded image."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import open3d as o3d
import trimesh


@dataclass
class View:
    """One rendered view. `depth` is the ray distance to the surface (inf where nothing is hit)."""

    eye: np.ndarray  # (3,)
    intrinsic: np.ndarray  # (3, 3)
    extrinsic: np.ndarray  # (4, 4) world -> camera (open3d convention: +z forward)
    depth: np.ndarray  # (H, W)
    normals: np.ndarray  # (H, W, 3)
    triangle: np.ndarray  # (H, W) hit triangle id, -1 where nothing is hit
    rgb: np.ndarray  # (H, W, 3) uint8, Lambert shading on grey (what an image model sees)


def tensor(array: np.ndarray) -> Any:
    """An open3d tensor sharing a numpy array (open3d's stubs list only the (array, dtype, device) form)."""
    return o3d.core.Tensor(array)  # type: ignore[call-overload]


def raycasting_scene(mesh: trimesh.Trimesh) -> o3d.t.geometry.RaycastingScene:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(tensor(mesh.vertices.astype(np.float32)), tensor(mesh.faces.astype(np.uint32)))
    return scene


def view_directions(n_yaw: int = 8, pitches_deg: tuple[float, ...] = (20.0, 55.0)) -> np.ndarray:
    """Unit vectors from the object towards the cameras: n_yaw yaws x the given elevations (UAD: 8 x 2)."""
    dirs = []
    for p in np.radians(pitches_deg):
        for y in np.linspace(0, 2 * np.pi, n_yaw, endpoint=False):
            dirs.append([np.cos(p) * np.cos(y), np.cos(p) * np.sin(y), np.sin(p)])
    return np.array(dirs)


def render_views(mesh: trimesh.Trimesh, scene: o3d.t.geometry.RaycastingScene | None = None, size: int = 128,
                 n_yaw: int = 8, pitches_deg: tuple[float, ...] = (20.0, 55.0), fov_deg: float = 40.0) -> list[View]:
    """Render `n_yaw * len(pitches_deg)` views around the mesh, each framing the whole object."""
    scene = scene or raycasting_scene(mesh)
    center = mesh.bounds.mean(axis=0)
    radius = float(np.linalg.norm(mesh.extents)) / 2
    dist = radius / np.sin(np.radians(fov_deg) / 2) * 1.05
    light = np.array([0.3, 0.2, 1.0]) / np.linalg.norm([0.3, 0.2, 1.0])
    views = []
    f = size / 2 / np.tan(np.radians(fov_deg) / 2)
    intrinsic = np.array([[f, 0, size / 2], [0, f, size / 2], [0, 0, 1]])
    for d in view_directions(n_yaw, pitches_deg):
        eye = center + dist * d
        fwd = (center - eye) / np.linalg.norm(center - eye)
        right = np.cross(fwd, [0, 0, 1])
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)
        rot = np.stack([right, down, fwd])
        extrinsic = np.eye(4)
        extrinsic[:3, :3] = rot
        extrinsic[:3, 3] = -rot @ eye
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            intrinsic_matrix=tensor(intrinsic), extrinsic_matrix=tensor(extrinsic),
            width_px=size, height_px=size)
        hit = scene.cast_rays(rays)
        t = hit["t_hit"].numpy()
        depth = t * np.linalg.norm(rays.numpy()[..., 3:], axis=-1)
        normals = hit["primitive_normals"].numpy()
        tri = hit["primitive_ids"].numpy().astype(np.int64)
        miss = ~np.isfinite(depth)
        tri[miss] = -1
        shade = np.abs(normals @ light) * 0.75 + 0.2
        rgb = np.where(miss[..., None], 255, np.clip(shade * 255, 0, 255)[..., None].repeat(3, -1)).astype(np.uint8)
        views.append(View(eye, intrinsic, extrinsic, depth, normals, tri, rgb))
    return views


def project(points: np.ndarray, view: View) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel (u, v) integer coordinates of points, their distance from the eye, and whether they fall inside."""
    cam = points @ view.extrinsic[:3, :3].T + view.extrinsic[:3, 3]
    z = np.maximum(cam[:, 2], 1e-9)
    uv = (cam[:, :2] / z[:, None]) * view.intrinsic[[0, 1], [0, 1]] + view.intrinsic[:2, 2]
    u, v = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    h, w = view.depth.shape
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h) & (cam[:, 2] > 0)
    dist = np.linalg.norm(points - view.eye, axis=1)
    return np.stack([u, v], axis=1), dist, inside


def visibility(points: np.ndarray, views: list[View], tolerance: float) -> np.ndarray:
    """(N, K) bool: point n is seen in view k (its distance matches the depth image within `tolerance`)."""
    vis = np.zeros((len(points), len(views)), dtype=bool)
    for k, view in enumerate(views):
        uv, dist, inside = project(points, view)
        d = np.full(len(points), np.inf)
        d[inside] = view.depth[uv[inside, 1], uv[inside, 0]]
        vis[:, k] = inside & (np.abs(d - dist) <= tolerance)
    return vis
