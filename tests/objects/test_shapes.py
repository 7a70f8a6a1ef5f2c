"""Building blocks: hollow tubes stay hollow for the physics, and a wall is open where a spout's bore crosses it."""

from __future__ import annotations

import numpy as np

from funcanon.objects.shapes import Bore, tube, vessel


def test_hollow_tubes_stay_hollow_in_the_physics() -> None:
    path = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.05], [0.0, 0.0, 0.1]])
    part = tube(path, 0.01, "spout", inner=0.007)
    for piece in part.convex:
        r = np.hypot(piece[:, 0], piece[:, 1])
        assert r.min() > 0.006  # no piece reaches the bore's centre line


def _walled(points: np.ndarray, part: object) -> np.ndarray:
    from scipy.spatial import Delaunay

    hulls = [Delaunay(c) for c in part.convex]  # type: ignore[attr-defined]
    return np.array([any(h.find_simplex(q[None])[0] >= 0 for h in hulls) for q in points])


def _bore(centre_z: float, radius: float) -> Bore:
    """A horizontal bore along -x through a 5 cm wall, at `centre_z`."""
    return Bore(np.array([-0.04, 0.0, centre_z]), np.array([-1.0, 0.0, 0.0]), radius, 0.02)


def test_a_wall_built_around_a_bore_is_open_there_and_only_there() -> None:
    """A bug fixed: a wall was opened by dropping whole pieces (bands as tall as the hole, 5 degrees wide), which
    left gaps beside the spout's tube where the liquid ran out at the floor; now the wall's columns are cut to
    the bore's own heights."""
    body = vessel([(0.05, 0.0), (0.05, 0.12)], thickness=0.004, rim_band=0.012, bore=_bore(0.06, 0.008))
    axis = np.array([[-x, 0.0, 0.06] for x in (0.0465, 0.048, 0.0495)])
    inside_bore = np.array([[-0.048, 0.005 * np.cos(t), 0.06 + 0.005 * np.sin(t)] for t in np.linspace(0, 6, 8)])
    assert not _walled(axis, body).any() and not _walled(inside_bore, body).any()
    above_below = np.array([[-0.048, 0.0, z] for z in (0.01, 0.03, 0.045, 0.075, 0.09, 0.11)])
    beside = np.array([[-0.048 * np.cos(a), 0.048 * np.sin(a), 0.06] for a in (-0.3, 0.3)])
    assert _walled(above_below, body).all() and _walled(beside, body).all()


def test_a_thin_band_across_a_bore_is_cut_as_well() -> None:
    """A bug fixed: a band thinner than the spacing of the bore's points (a profile's cut) was left whole, a
    membrane across the spout's root that held the liquid in the teapots."""
    profile = [(0.05, 0.0), (0.05, 0.0600), (0.05, 0.0603), (0.05, 0.12)]  # a 0.3 mm band across the bore
    body = vessel(profile, thickness=0.004, rim_band=0.012, bore=_bore(0.06, 0.008))
    assert not _walled(np.array([[-0.048, 0.0, 0.06015], [-0.048, 0.003, 0.06015]]), body).any()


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
