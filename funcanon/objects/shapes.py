"""Labelled building blocks for procedural objects: surfaces of revolution, swept tubes, boxes.

Each block is a `Part`: a trimesh mesh, one part label per face, and convex pieces for the physics engine
(a hollow vessel is many convex wall pieces, never one hull, so that it can hold liquid particles). Pieces
are kept as point sets; their hulls are built only when asked for.
"""

from __future__ import annotations

import itertools
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from typing import cast

import numpy as np
import trimesh

HOLED_SECTORS = 144  # a wall band that a bore goes through: 2.5 degree columns (3 mm at a 7 cm radius)
HOLED_LAYERS = 3  # and where the bore passes, shells across the wall's thickness

PART_LABELS: tuple[str, ...] = ("body", "handle", "spout", "rim", "interior", "base", "top", "shelf", "stem")


@dataclass
class Part:
    """A mesh with a label per face and its convex decomposition (each piece the hull of a point set)."""

    mesh: trimesh.Trimesh
    labels: np.ndarray  # (F,) str
    convex: list[np.ndarray] = field(default_factory=list)  # (k, 3) points per convex piece
    _hulls: list[trimesh.Trimesh] | None = field(default=None, repr=False, compare=False)

    def transformed(self, matrix: np.ndarray) -> Part:
        m = self.mesh.copy()
        m.apply_transform(matrix)
        return Part(m, self.labels.copy(), [trimesh.transform_points(c, matrix) for c in self.convex])

    def convex_meshes(self) -> list[trimesh.Trimesh]:
        """The convex pieces as meshes (for collision shapes); computed once per part."""
        if self._hulls is None:
            self._hulls = [h for c in self.convex if (h := _hull(c)) is not None]
        return self._hulls


def combine(parts: Sequence[Part]) -> Part:
    """One mesh from several parts; labels and convex pieces are kept."""
    mesh = cast(trimesh.Trimesh, trimesh.util.concatenate([p.mesh for p in parts]))
    labels = np.concatenate([p.labels for p in parts])
    return Part(mesh, labels, [c for p in parts for c in p.convex])


def _hull(points: np.ndarray) -> trimesh.Trimesh | None:
    try:
        hull = trimesh.Trimesh(vertices=points).convex_hull
    except Exception:  # qhull refuses flat or degenerate point sets
        return None
    return hull if hull.volume > 1e-12 else None


def revolve(profile: Sequence[tuple[float, float]], seg_labels: Sequence[str], sections: int = 48,
            solids: Sequence[np.ndarray] = (), solid_sectors: int | Sequence[int] = 16) -> Part:
    """Surface of revolution about z of a polyline of (r, z) points; segment i gets seg_labels[i].

    A closed vessel starts and ends on the axis (r = 0). `solids` are convex (r, z) cross-sections of the
    solid (wall bands, the floor); each is revolved in `solid_sectors` convex pieces for the physics engine (one
    count for all, or one per solid).
    """
    prof = np.asarray(profile, dtype=float)
    n = len(prof)
    assert len(seg_labels) == n - 1
    theta = np.linspace(0.0, 2 * np.pi, sections, endpoint=False)
    c, s = np.cos(theta), np.sin(theta)
    verts: list[np.ndarray] = []
    index = np.zeros((n, sections), dtype=int)
    for i, (r, z) in enumerate(prof):
        if r <= 1e-9:
            index[i, :] = len(verts)
            verts.append(np.array([0.0, 0.0, z]))
        else:
            for j in range(sections):
                index[i, j] = len(verts)
                verts.append(np.array([r * c[j], r * s[j], z]))
    faces, labels = [], []
    for i in range(n - 1):
        for j in range(sections):
            k = (j + 1) % sections
            a, b, cc, d = index[i, j], index[i, k], index[i + 1, k], index[i + 1, j]
            for tri in ((a, b, cc), (a, cc, d)):
                if len(set(tri)) == 3:
                    faces.append(tri)
                    labels.append(seg_labels[i])
    mesh = trimesh.Trimesh(np.array(verts), np.array(faces), process=False)
    mesh.fix_normals()
    convex = []
    counts = [solid_sectors] * len(solids) if isinstance(solid_sectors, int) else list(solid_sectors)
    for section, sectors in zip(solids, counts, strict=True):
        sec = np.asarray(section, dtype=float)
        if _holds_axis(sec):  # a convex section along the axis revolves into one convex solid (a floor disc)
            convex.append(np.array([(r * np.cos(t), r * np.sin(t), z) for r, z in sec for t in theta]))
            continue
        for j in range(sectors):
            t0, t1 = 2 * np.pi * j / sectors, 2 * np.pi * (j + 1.05) / sectors
            convex.append(np.array([(r * np.cos(t), r * np.sin(t), z) for r, z in section
                                    for t in (t0, (t0 + t1) / 2, t1)]))
    return Part(mesh, np.array(labels), convex)


def _holds_axis(section: np.ndarray) -> bool:
    """Whether an (r, z) section holds the axis over its whole height: its lowest and highest points include r = 0."""
    z = section[:, 1]
    return bool(np.any((section[:, 0] < 1e-9) & (z <= z.min() + 1e-12))
                and np.any((section[:, 0] < 1e-9) & (z >= z.max() - 1e-12)))


def _straight_runs(r_out: np.ndarray, r_in: np.ndarray, zs: np.ndarray, start: int, tolerance: float,
                   forced: Collection[int] = ()) -> list[int]:
    """Indices from `start` that cut a wall profile into runs along which both sides stay within `tolerance` (m)
    of a straight line: each run is one convex band (fewer collision pieces, the same wall to 0.5 mm). A run
    always ends at a `forced` index."""
    cuts, k = [start], start
    while k < len(zs) - 1:
        m = k + 1
        while m + 1 < len(zs) and m not in forced and all(_off_line(side, zs, k, m + 1) <= tolerance
                                                          for side in (r_out, r_in)):
            m += 1
        cuts.append(m)
        k = m
    return cuts


def _off_line(r: np.ndarray, z: np.ndarray, a: int, b: int) -> float:
    """Largest distance of profile points a..b from the straight line through points a and b."""
    p = np.stack([r[a:b + 1], z[a:b + 1]], axis=1)
    d = p[-1] - p[0]
    rel = p - p[0]
    return float(np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0]).max() / max(np.linalg.norm(d), 1e-12))


def vessel(outer: Sequence[tuple[float, float]], thickness: float, rim_band: float, sections: int = 48,
           bore: Bore | None = None) -> Part:
    """A hollow open vessel from its outer wall profile [(r, z)] (bottom to top, first point at z = 0).

    Faces are labelled base (outer bottom), body (outer wall), rim (the top of the wall and a band of
    `rim_band` below it, inside and out) and interior (inner wall and floor). Convex pieces: the floor
    and the wall, band by band and sector by sector. `bore` (a spout's, where it crosses the wall) opens a hole
    for the physics: the bands it crosses are built in narrow cells, each cut where the bore passes, so the
    hole is the bore's own shape and no wider (the visual mesh stays whole).
    """
    out = np.asarray(outer, dtype=float)
    h = out[-1, 1]
    z_band = h - rim_band
    hole = [] if bore is None else [float(np.clip(z, thickness, h)) for z in bore.z_range()]
    zs = np.unique(np.concatenate([out[:, 1], [z_band, thickness], hole]))
    zs = zs[(zs >= 0) & (zs <= h)]
    r_out = np.interp(zs, out[:, 1], out[:, 0])
    r_in = np.maximum(r_out - thickness, thickness)
    prof: list[tuple[float, float]] = [(0.0, 0.0)]
    labels: list[str] = []
    for r, z in zip(r_out, zs, strict=True):
        labels.append("base" if not labels else ("rim" if z > z_band + 1e-9 else "body"))
        prof.append((r, z))
    prof.append((r_in[-1], h))
    labels.append("rim")
    inner = [(ri, z) for ri, z in zip(r_in[::-1], zs[::-1], strict=True) if z >= thickness - 1e-12]
    for ri, z in inner[1:]:
        labels.append("rim" if z >= z_band - 1e-9 and prof[-1][1] > z_band + 1e-9 else "interior")
        prof.append((ri, z))
    prof.append((0.0, thickness))
    labels.append("interior")
    solids = [np.array([(0, 0), (r_out[0], 0), (r_in[np.searchsorted(zs, thickness)], thickness), (0, thickness)])]
    first = int(np.searchsorted(zs, thickness, side="right")) - 1  # the band the floor's top lies in
    forced = {int(np.searchsorted(zs, z)) for z in hole}
    cuts = _straight_runs(r_out, r_in, zs, max(first, 0), tolerance=5e-4, forced=forced)
    holed: list[np.ndarray] = []
    for k, m in itertools.pairwise(cuts):
        section = np.array([(r_out[k], zs[k]), (r_out[m], zs[m]), (r_in[m], zs[m]), (r_in[k], zs[k])])
        if bore is not None and hole[0] - 1e-9 <= zs[k] < hole[1] - 1e-9:
            holed.extend(_holed_band(section, bore))
        else:
            solids.append(section)
    part = revolve(prof, labels, sections, solids, 16)
    part.convex.extend(holed)
    return part


@dataclass(frozen=True)
class Bore:
    """A straight cylindrical hole: from `origin` along the unit `direction` for `length` (m), `radius` across."""

    origin: np.ndarray
    direction: np.ndarray
    radius: float
    length: float

    def contains(self, points: np.ndarray) -> np.ndarray:
        rel = points - self.origin
        t = rel @ self.direction
        perp = np.linalg.norm(rel - t[..., None] * self.direction, axis=-1)
        return (t >= 0.0) & (t <= self.length) & (perp <= self.radius)

    def z_range(self) -> tuple[float, float]:
        ends = np.array([self.origin[2], self.origin[2] + self.length * self.direction[2]])
        return float(ends.min() - self.radius), float(ends.max() + self.radius)


def _holed_band(section: np.ndarray, bore: Bore, sectors: int = HOLED_SECTORS, layers: int = HOLED_LAYERS,
                dz: float = 4e-4) -> list[np.ndarray]:
    """A wall band (its (r, z) section: outer bottom, outer top, inner top, inner bottom) in `sectors` columns,
    each in `layers` shells across the wall's thickness, each cell without the heights at which the bore passes
    through it (tested on a grid of the cell's points `dz` apart in height): an inclined bore spans other heights
    at the inner face than at the outer, and leaves no gap under the spout's tube nor a piece across the bore."""
    (ro0, z0), (ro1, z1), (ri1, _), (ri0, _) = section
    zs = np.linspace(z0, z1, max(2, int(np.ceil((z1 - z0) / dz)) + 1))
    u = (zs - z0) / (z1 - z0)
    r_in, r_out = ri0 + u * (ri1 - ri0), ro0 + u * (ro1 - ro0)
    pieces = []
    for j in range(sectors):
        t0, t1 = 2 * np.pi * j / sectors, 2 * np.pi * (j + 1.05) / sectors
        ts, ang = (t0, (t0 + t1) / 2, t1), np.linspace(t0, t1, 5)
        hits = []
        for k in range(layers):
            r = r_in[:, None] + np.linspace(k / layers, (k + 1) / layers, 3)[None, :] * (r_out - r_in)[:, None]
            pts = np.stack([r[:, :, None] * np.cos(ang), r[:, :, None] * np.sin(ang),
                            np.broadcast_to(zs[:, None, None], (len(zs), 3, 5))], axis=-1)
            hits.append(bore.contains(pts).any(axis=(1, 2)))
        cells = [(0.0, 1.0, None)] if not any(h.any() for h in hits) else \
            [(k / layers, (k + 1) / layers, hits[k]) for k in range(layers)]
        for f0, f1, hit in cells:
            spans = [(z0, z1)] if hit is None or not hit.any() else \
                [(z0, max(z0, zs[hit].min() - dz)), (min(z1, zs[hit].max() + dz), z1)]
            for za, zb in spans:
                if zb - za < 3e-4:
                    continue
                cell = []
                for z in (za, zb):
                    v = (z - z0) / (z1 - z0)
                    a_in, a_out = ri0 + v * (ri1 - ri0), ro0 + v * (ro1 - ro0)
                    for rr in (a_in + f0 * (a_out - a_in), a_in + f1 * (a_out - a_in)):
                        cell += [(rr * np.cos(t), rr * np.sin(t), z) for t in ts]
                pieces.append(np.array(cell))
    return pieces


def _frames(path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normal and binormal along a path by parallel transport (no twist)."""
    tangents = np.gradient(path, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    ref = np.array([0.0, 0.0, 1.0]) if abs(tangents[0][2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    normal = np.cross(tangents[0], ref)
    normal /= np.linalg.norm(normal)
    normals, binormals = [], []
    for t in tangents:
        normal = normal - np.dot(normal, t) * t
        normal /= np.linalg.norm(normal)
        normals.append(normal)
        binormals.append(np.cross(t, normal))
    return np.array(normals), np.array(binormals)


def tube(path: np.ndarray, radius: float | np.ndarray, label: str, sections: int = 16,
         aspect: float = 1.0, inner: float | np.ndarray | None = None) -> Part:
    """A tube swept along a 3-D path, capped at both ends (or open and hollow when `inner` radius is given).

    `aspect` flattens the cross-section (a flat handle); radii may vary along the path (a tapered spout).
    """
    path = np.asarray(path, dtype=float)
    m = len(path)
    radii = np.broadcast_to(np.asarray(radius, dtype=float), (m,))
    nrm, bin_ = _frames(path)
    ang = np.linspace(0, 2 * np.pi, sections, endpoint=False)

    def rings(r: np.ndarray) -> np.ndarray:
        return (path[:, None, :] + r[:, None, None] * (np.cos(ang)[None, :, None] * nrm[:, None, :]
                + aspect * np.sin(ang)[None, :, None] * bin_[:, None, :]))

    outer = rings(radii)
    verts = [outer.reshape(-1, 3)]
    faces = []

    def band(off: int, flip: bool) -> None:
        for i in range(m - 1):
            for j in range(sections):
                k = (j + 1) % sections
                a, b, c, d = off + i * sections + j, off + i * sections + k, off + (i + 1) * sections + k, \
                    off + (i + 1) * sections + j
                faces.extend([(a, c, b), (a, d, c)] if not flip else [(a, b, c), (a, c, d)])

    band(0, False)
    if inner is None:
        centers = m * sections
        verts.append(path[[0, -1]])
        for j in range(sections):
            k = (j + 1) % sections
            faces.append((centers, k, j))
            faces.append((centers + 1, (m - 1) * sections + j, (m - 1) * sections + k))
    else:
        inner_r = np.broadcast_to(np.asarray(inner, dtype=float), (m,))
        verts.append(rings(inner_r).reshape(-1, 3))
        off = m * sections
        band(off, True)
        for i in (0, m - 1):  # annular end caps
            for j in range(sections):
                k = (j + 1) % sections
                a, b, c, d = i * sections + j, i * sections + k, off + i * sections + k, off + i * sections + j
                faces.extend([(a, b, c), (a, c, d)])
    mesh = trimesh.Trimesh(np.vstack(verts), np.array(faces), process=False)
    mesh.fix_normals()
    if inner is None:
        convex = [outer[i : i + 2].reshape(-1, 3) for i in range(m - 1)]
    else:  # a hollow tube stays hollow for the physics: annular sector pieces, so liquid can run through it
        bore = rings(np.broadcast_to(np.asarray(inner, dtype=float), (m,)))
        step = max(1, sections // 8)
        arcs = [np.arange(j, j + step + 1) % sections for j in range(0, sections, step)]
        convex = [np.concatenate([outer[i : i + 2][:, a], bore[i : i + 2][:, a]]).reshape(-1, 3)
                  for i in range(m - 1) for a in arcs]
    return Part(mesh, np.full(len(mesh.faces), label), convex)


def box(extents: Sequence[float], center: Sequence[float], labels: dict[str, str] | str) -> Part:
    """An axis-aligned box; `labels` maps face directions ('+x', '-x', ..., '+z') to part labels."""
    mesh = trimesh.creation.box(extents=extents)
    mesh.apply_translation(center)
    if isinstance(labels, str):
        face_labels = np.full(len(mesh.faces), labels)
    else:
        face_labels = np.empty(len(mesh.faces), dtype=object)
        for f, n in enumerate(mesh.face_normals):
            axis = int(np.argmax(np.abs(n)))
            face_labels[f] = labels.get(("+" if n[axis] > 0 else "-") + "xyz"[axis], labels.get("*", "body"))
        face_labels = face_labels.astype(str)
    return Part(mesh, face_labels, [np.asarray(mesh.vertices).copy()])
