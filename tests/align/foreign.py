"""Meshes made the way other tools make them, not by this project's families: surfaces of revolution without
thickness or bottom, parts overlapping as a soup instead of joined, lids and knobs fused, shells apart, Y-up
exports, scan noise and holes. Each builder returns the mesh and where its parts are (metres, z up)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh


@dataclass
class Foreign:
    """A mesh and its parts' reference points: a handle's centre, a spout's outlet, an opening's centre."""

    mesh: trimesh.Trimesh
    parts: dict[str, np.ndarray] = field(default_factory=dict)


def _revolved(profile: list[tuple[float, float]], sections: int = 48) -> trimesh.Trimesh:
    """A single surface (no thickness) swept about z from (radius, height) pairs."""
    return trimesh.creation.revolve(np.array(profile, dtype=float), sections=sections)


def _tube(start: np.ndarray, end: np.ndarray, r0: float, r1: float, sections: int = 24) -> trimesh.Trimesh:
    """An open-ended tapered tube (no caps, no thickness) from start to end."""
    length = float(np.linalg.norm(end - start))
    tube = trimesh.creation.revolve(np.array([[r0, 0.0], [r1, length]]), sections=sections)
    tube.apply_transform(trimesh.geometry.align_vectors([0, 0, 1], (end - start) / length))
    tube.apply_translation(start)
    return tube


def _loop(centre: np.ndarray, major: float, minor: float, normal: np.ndarray) -> trimesh.Trimesh:
    """A ring (torus) whose plane has the given normal."""
    ring = trimesh.creation.torus(major_radius=major, minor_radius=minor, major_sections=32, minor_sections=12)
    ring.apply_transform(trimesh.geometry.align_vectors([0, 0, 1], normal))
    ring.apply_translation(centre)
    return ring


def teapot() -> Foreign:
    """A modelled teapot: one bottomless surface with its lid fused on, a knob, a ring handle and an open spout that
    overlap the body instead of joining it."""
    body = _revolved([(0.055, 0.0), (0.07, 0.03), (0.075, 0.055), (0.065, 0.085), (0.045, 0.1), (0.03, 0.11),
                      (0.0, 0.115)])
    knob = trimesh.creation.uv_sphere(radius=0.012, count=[12, 12])
    knob.apply_translation([0, 0, 0.122])
    handle = _loop(np.array([-0.085, 0.0, 0.06]), 0.032, 0.006, np.array([0.0, 1.0, 0.0]))
    start, end = np.array([0.05, 0.0, 0.035]), np.array([0.135, 0.0, 0.1])
    spout = _tube(start, end, 0.016, 0.007)
    mesh = trimesh.util.concatenate([body, knob, handle, spout])
    return Foreign(mesh, {"handle": np.array([-0.105, 0.0, 0.06]), "outlet": end, "opening": np.array([0, 0, 0.11])})


def kettle() -> Foreign:
    """A modelled kettle: a closed cylinder-like body, a handle arching over its lid, a short spout low on the side."""
    body = _revolved([(0.0, 0.0), (0.08, 0.0), (0.085, 0.1), (0.06, 0.16), (0.0, 0.17)])
    arch = trimesh.creation.torus(major_radius=0.05, minor_radius=0.008, major_sections=32, minor_sections=12)
    arch.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    arch.apply_translation([0.0, 0.0, 0.15])
    keep = arch.vertices[arch.faces].mean(axis=1)[:, 2] > 0.16  # the half above the lid
    arch.update_faces(keep)
    arch.remove_unreferenced_vertices()
    start, end = np.array([0.07, 0.0, 0.05]), np.array([0.15, 0.0, 0.13])
    spout = _tube(start, end, 0.018, 0.008)
    mesh = trimesh.util.concatenate([body, arch, spout])
    return Foreign(mesh, {"handle": np.array([0.0, 0.0, 0.2]), "outlet": end, "opening": np.array([0, 0, 0.17])})


def mug_shells(gap: float = 0.0) -> Foreign:
    """A mug made of separate shells: a cup with a thin wall and a floor, and a ring handle (`gap` m off the wall)."""
    r, h, t = 0.04, 0.095, 0.004
    outer = _revolved([(0.0, 0.0), (r, 0.0), (r, h)])
    inner = _revolved([(r - t, h), (r - t, t), (0.0, t)])
    rim = trimesh.creation.annulus(r_min=r - t, r_max=r, height=1e-4)
    rim.apply_translation([0, 0, h])
    handle = _loop(np.array([r + gap + 0.012, 0.0, 0.05]), 0.028, 0.005, np.array([0.0, 1.0, 0.0]))
    keep = handle.vertices[handle.faces].mean(axis=1)[:, 0] > r + gap  # the part outside the wall
    handle.update_faces(keep)
    handle.remove_unreferenced_vertices()
    mesh = trimesh.util.concatenate([outer, inner, rim, handle])
    return Foreign(mesh, {"handle": np.array([r + gap + 0.035, 0.0, 0.05]), "opening": np.array([0, 0, h])})


def scanned(found: Foreign, noise: float = 0.0007, holes: float = 0.02, seed: int = 0) -> Foreign:
    """The same object as a scanner gives it: subdivided, vertex noise, a few percent of its faces missing."""
    rng = np.random.default_rng(seed)
    m = found.mesh.copy()
    while len(m.faces) < 20000:
        m = m.subdivide()
    m.vertices = m.vertices + rng.normal(0.0, noise, m.vertices.shape)
    m.update_faces(rng.random(len(m.faces)) > holes)
    m.remove_unreferenced_vertices()
    return Foreign(m, found.parts)


def y_up(found: Foreign) -> Foreign:
    """The same object written by a Y-up tool (+y up)."""
    t = trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0])
    m = found.mesh.copy().apply_transform(t)
    return Foreign(m, {k: trimesh.transform_points(v[None], t)[0] for k, v in found.parts.items()})


def jug(lip: float = 0.016) -> Foreign:
    """A jug with a pouring lip: a thin-walled open cylinder whose rim is drawn out by `lip` m over 50 degrees on
    the +x side, a ring handle opposite (each shell apart, as a modeller leaves them)."""
    r, h, t = 0.05, 0.16, 0.003
    outer = _revolved([(0.0, 0.0), (r, 0.0), (r, h)], sections=72)
    inner = _revolved([(r - t, h), (r - t, t), (0.0, t)], sections=72)
    cup = trimesh.util.concatenate([outer, inner])
    v = cup.vertices
    ang = np.arctan2(v[:, 1], v[:, 0])
    rad = np.linalg.norm(v[:, :2], axis=1)
    pull = lip * np.clip(1 - np.abs(ang) / np.radians(25), 0, 1) * np.clip((v[:, 2] - 0.7 * h) / (0.3 * h), 0, 1)
    scale = np.where(rad > 1e-9, (rad + pull) / np.maximum(rad, 1e-9), 1.0)
    cup.vertices = np.c_[v[:, 0] * scale, v[:, 1] * scale, v[:, 2]]
    handle = _loop(np.array([-(r + 0.012), 0.0, 0.09]), 0.035, 0.006, np.array([0.0, 1.0, 0.0]))
    keep = handle.vertices[handle.faces].mean(axis=1)[:, 0] < -r
    handle.update_faces(keep)
    handle.remove_unreferenced_vertices()
    return Foreign(trimesh.util.concatenate([cup, handle]),
                   {"outlet": np.array([r + lip, 0.0, h]), "handle": np.array([-(r + 0.045), 0.0, 0.09]),
                    "opening": np.array([0.0, 0.0, h])})
