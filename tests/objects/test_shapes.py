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


def test_a_wall_made_to_be_pierced_loses_only_the_hole() -> None:
    """A bug fixed: a straight wall is one band from floor to rim, so piercing it for a spout took out a sector of
    wall 22 degrees wide and as tall as the vessel, and the liquid ran out at the floor (kettles, watering cans)."""
    from scipy.spatial import Delaunay

    body = vessel([(0.05, 0.0), (0.05, 0.12)], thickness=0.004, rim_band=0.012, pierced=(0.05, 0.07))
    hole = np.array([[-0.048, 0.0, 0.06], [-0.052, 0.0, 0.06]])
    opened = pierce(body, hole)

    def walled(points: np.ndarray, part: object) -> np.ndarray:
        hulls = [Delaunay(c) for c in part.convex]  # type: ignore[attr-defined]
        return np.array([any(h.find_simplex(q[None])[0] >= 0 for h in hulls) for q in points])

    above_below = np.array([[-0.048, 0.0, z] for z in (0.01, 0.03, 0.045, 0.075, 0.09, 0.11)])
    beside = np.array([[-0.048 * np.cos(a), 0.048 * np.sin(a), 0.06] for a in (-0.3, 0.3)])
    assert walled(above_below, opened).all() and walled(beside, opened).all()
    assert not walled(hole, opened).any() and 1 <= len(body.convex) - len(opened.convex) <= 2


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
