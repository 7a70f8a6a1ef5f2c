"""The cavity of an open container from its ground-truth part labels: where liquid is poured in and where it is
counted. A radius profile over height, about the container's axis, in the object's own frame."""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise

import numpy as np

from funcanon.objects.families import ProceduralObject
from funcanon.sim.world import World


@dataclass(frozen=True)
class Cavity:
    """Inner radius `radius[k]` at height `z[k]` about the vertical axis through `center` (object frame)."""

    center: tuple[float, float]
    z: np.ndarray
    radius: np.ndarray

    @property
    def floor(self) -> float:
        return float(self.z[0])

    @property
    def top(self) -> float:
        return float(self.z[-1])

    @classmethod
    def of(cls, obj: ProceduralObject, bins: int = 12) -> Cavity:
        """From the inner wall and floor ("interior") and the rim band above them."""
        mesh, labels = obj.mesh, obj.labels
        inner = np.unique(mesh.faces[labels == "interior"].reshape(-1))
        if len(inner) == 0:
            raise ValueError(f"a {obj.category} has no cavity (no 'interior' faces)")
        pts = mesh.vertices[inner]
        center = np.asarray(obj.axis_xy, dtype=float)
        r = np.linalg.norm(pts[:, :2] - center, axis=1)
        floor, wall_top = float(pts[:, 2].min()), float(pts[:, 2].max())
        edges = np.linspace(floor, wall_top, bins + 1)
        zs, rs = [floor], [float(r[pts[:, 2] <= edges[1]].max())]
        for lo, hi in pairwise(edges[1:]):
            sel = (pts[:, 2] > lo) & (pts[:, 2] <= hi)
            if sel.any():
                zs.append(float(hi))
                rs.append(float(r[sel].max()))
        zs.append(float(mesh.bounds[1, 2]))  # the rim band: as wide as the wall's top
        rs.append(rs[-1])
        return cls((float(center[0]), float(center[1])), np.array(zs), np.array(rs))

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Which points (N x 3, object frame) lie inside the cavity, `margin` m inside its wall."""
        p = np.atleast_2d(points)
        r = np.linalg.norm(p[:, :2] - np.asarray(self.center), axis=1)
        z = p[:, 2]
        wall = np.interp(z, self.z, self.radius)
        return (z >= self.floor - 0.005) & (z <= self.top) & (r <= wall - margin)


LIQUID_RADIUS = 0.0025  # m: a particle of the liquid, narrower than the bore at a spout's tip (8-15 mm across)


def pour_liquid(world: World, name: str, obj: ProceduralObject, n: int, radius: float | None = None) -> Cavity:
    """Fill container `name` (the world's instance of `obj`) with `n` particles; returns its cavity."""
    cav = Cavity.of(obj)
    radius = LIQUID_RADIUS if radius is None else radius
    world.fill(name, n, radius, cav.center, float(cav.radius[0]) - 0.002, cav.floor)
    return cav


def fraction_inside(world: World, name: str, cavity: Cavity) -> float:
    """Share of the world's particles inside container `name`'s cavity."""
    if not world.particles:
        return 0.0
    return float(cavity.contains(world.particle_positions(frame=name)).mean())
