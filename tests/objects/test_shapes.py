"""Building blocks: hollow tubes stay hollow for the physics, and a wall can be pierced for a spout."""

from __future__ import annotations

import numpy as np

from funcanon.objects.shapes import pierce, tube, vessel


def test_hollow_tubes_stay_hollow_in_the_physics() -> None:
    path = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.05], [0.0, 0.0, 0.1]])
    part = tube(path, 0.01, "spout", inner=0.007)
    for piece in part.convex:
        r = np.hypot(piece[:, 0], piece[:, 1])
        assert r.min() > 0.006  # no piece reaches the bore's centre line


def test_pierce_opens_the_wall_where_the_points_are() -> None:
    from scipy.spatial import Delaunay

    body = vessel([(0.05, 0.0), (0.05, 0.12)], thickness=0.004, rim_band=0.012)
    hole = np.array([[-0.048, 0.0, 0.06], [-0.052, 0.0, 0.06]])  # through the wall on the -x side

    def blocked(part: object) -> bool:
        return any(Delaunay(c).find_simplex(hole).max() >= 0 for c in part.convex)  # type: ignore[attr-defined]

    assert blocked(body)
    opened = pierce(body, hole)
    assert not blocked(opened) and 1 <= len(body.convex) - len(opened.convex) <= 2
    assert opened.mesh is body.mesh  # the visual mesh is unchanged
