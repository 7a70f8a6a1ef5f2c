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


def test_a_straight_wall_is_one_band_and_a_curved_one_follows_its_curve() -> None:
    from scipy.spatial import Delaunay

    straight = vessel([(0.04, 0.0), (0.04, 0.05), (0.04, 0.1)], 0.003, rim_band=0.01)
    assert len(straight.convex) == 1 + 16  # the floor disc, and one band of 16 sectors from floor to rim
    z = np.linspace(0.0, 0.1, 21)
    r = 0.03 + 0.04 * np.sin(z / 0.1 * np.pi / 2)
    curved = vessel(list(zip(r, z, strict=True)), 0.003, rim_band=0.01)
    assert 1 < (len(curved.convex) - 1) // 16 < 20  # fewer bands than the profile's 20 segments, more than one
    hulls = [Delaunay(c) for c in curved.convex]
    zs = np.linspace(0.01, 0.095, 12)
    rs = np.interp(zs, z, r)
    mid_wall = np.stack([rs - 0.0015, np.zeros_like(zs), zs], axis=1)
    cavity = np.stack([rs - 0.003 - 0.0008, np.zeros_like(zs), zs], axis=1)  # 0.8 mm inside the inner wall
    assert all(max(h.find_simplex(p[None])[0] for h in hulls) >= 0 for p in mid_wall)
    assert all(max(h.find_simplex(p[None])[0] for h in hulls) < 0 for p in cavity)
