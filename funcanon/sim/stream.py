"""Where a pour's liquid leaves its vessel, watched from the particles: each particle's last position inside the
vessel's convex hull (object frame) before it left, and the vessel's tilt then. The liquid's path is the
collision geometry's; this only records it."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from funcanon.objects.families import ProceduralObject
from funcanon.sim.world import World

HULL_MARGIN = 0.002  # m: a particle this far outside the hull's faces has left


@dataclass
class StreamLog:
    """Attach to a world holding vessel `name` filled with liquid; `exits` and `left_at` fill as it pours."""

    name: str
    obj: ProceduralObject
    every: int = 4  # physics steps between looks
    exits: dict[int, tuple[np.ndarray, float]] = field(default_factory=dict)  # particle -> (where, tilt deg)
    history: list[tuple[float, float]] = field(default_factory=list)  # (tilt deg, share of the liquid out)

    def __post_init__(self) -> None:
        self._faces = ConvexHull(self.obj.mesh.vertices).equations
        self._last: dict[int, np.ndarray] = {}

    def attach(self, world: World) -> StreamLog:
        world.observe(self._look, self.every)
        return self

    def _look(self, world: World) -> None:
        p = world.particle_positions(frame=self.name)
        inside = ((p @ self._faces[:, :3].T + self._faces[:, 3]) <= HULL_MARGIN).all(axis=1)
        tilt = tilt_deg(world.pose(self.name)[1])
        self.history.append((tilt, float(1.0 - inside.mean()) if len(p) else 0.0))
        for k in range(len(p)):
            if inside[k]:
                self._last[k] = p[k]
            elif k in self._last and k not in self.exits:
                self.exits[k] = (self._last[k], tilt)

    def exit_points(self) -> np.ndarray:
        """Where each particle that left crossed the hull (K x 3, object frame)."""
        return np.array([p for p, _ in self.exits.values()]).reshape(-1, 3)

    def tilt_when(self, share: float) -> float | None:
        """The vessel's tilt (deg) when `share` of the liquid had left it; None if it never did."""
        return next((t for t, out in self.history if out >= share), None)

    def deepest_tilt(self) -> float:
        return max((t for t, _ in self.history), default=0.0)


def tilt_deg(quat_xyzw: np.ndarray) -> float:
    """How far (deg) a body's z axis is tipped from the vertical."""
    up = Rotation.from_quat(quat_xyzw).apply([0.0, 0.0, 1.0])
    return float(np.degrees(np.arccos(np.clip(up[2], -1.0, 1.0))))
