"""Procedural families: labelled, seeded, varied, hollow containers with convex pieces."""

from __future__ import annotations

import numpy as np
import pytest

from funcanon.objects import APPLIES, CATEGORIES, make_object
from funcanon.objects.shapes import PART_LABELS

REQUIRED = {"mug", "cup", "teacup", "pitcher", "kettle", "teapot", "watering can", "bowl", "plant pot", "box",
            "can", "apple", "cookie", "cupboard", "basket"}
CONTAINERS = ("mug", "cup", "teacup", "pitcher", "kettle", "teapot", "watering can", "bowl", "plant pot", "basket")


def test_all_families_exist() -> None:
    assert set(CATEGORIES) == REQUIRED


@pytest.mark.parametrize("category", sorted(REQUIRED))
def test_instances_are_labelled_normalised_and_varied(category: str) -> None:
    objs = [make_object(category, s) for s in range(20)]
    for o in objs:
        assert len(o.labels) == len(o.mesh.faces)
        assert set(o.labels) <= set(PART_LABELS)
        for parts in APPLIES[category].values():
            assert any((o.labels == p).any() for p in parts), (category, parts)
        lo, hi = o.mesh.bounds
        assert lo[2] == pytest.approx(0, abs=1e-9)
        assert (lo[0] + hi[0]) / 2 == pytest.approx(0, abs=1e-9) and (lo[1] + hi[1]) / 2 == pytest.approx(0, abs=1e-9)
    sizes = np.array([o.mesh.extents for o in objs])
    assert np.ptp(sizes, axis=0).max() > 0.01, "instances should differ in size"
    yaws = [o.yaw_convention for o in objs]
    assert np.std(yaws) > 0.5, "yaw conventions should be random"
    again = make_object(category, 7)
    assert np.allclose(again.mesh.vertices, objs[7].mesh.vertices), "seeded: the same seed, the same object"


@pytest.mark.parametrize("category", CONTAINERS)
def test_containers_are_hollow_with_convex_wall_pieces(category: str) -> None:
    o = make_object(category, 0)
    assert (o.labels == "interior").any()
    hulls = o.part.convex_meshes()
    assert len(hulls) >= 8, "a hollow container is many convex pieces, not one hull"
    assert all(h.is_convex for h in hulls)
    # the pieces do not fill the cavity: a point in the middle of the interior lies in no hull
    interior = o.mesh.triangles_center[o.labels == "interior"]
    floor = interior[np.argmin(interior[:, 2])]
    probe = np.array([[*o.axis_xy, floor[2] + 0.3 * (o.mesh.bounds[1, 2] - floor[2])]])
    assert not any(h.contains(probe)[0] for h in hulls)


def test_handle_direction_follows_the_yaw_convention() -> None:
    for seed in range(5):
        o = make_object("mug", seed)
        handle = o.mesh.triangles_center[o.labels == "handle"].mean(axis=0)
        heading = np.arctan2(handle[1] - o.axis_xy[1], handle[0] - o.axis_xy[0])
        assert abs(np.angle(np.exp(1j * (heading - o.yaw_convention)))) < 0.05


def test_unknown_category() -> None:
    with pytest.raises(ValueError, match="unknown category 'spaceship'"):
        make_object("spaceship")


@pytest.mark.parametrize("category", ["kettle", "teapot", "watering can", "pitcher"])
def test_a_spouted_vessel_is_open_at_its_spout_and_walled_everywhere_else(category: str) -> None:
    """The bore through the wall is open; the wall above it and beside it holds the liquid."""
    from scipy.spatial import Delaunay

    o = make_object(category, 0)
    p = {k: float(v) for k, v in o.params.items() if not isinstance(v, str)}
    hulls = [Delaunay(h.vertices) for h in o.part.convex_meshes()]
    d = (o.inlet - np.array([*o.axis_xy, 0.0]))[:2]
    d /= np.linalg.norm(d)

    def in_wall(z: float, turn: float = 0.0) -> bool:
        h = p["height"]
        r = p["radius_bottom"] + (p["radius_top"] - p["radius_bottom"]) * z / h + p["bulge"] * np.sin(np.pi * z / h)
        c, s = np.cos(turn), np.sin(turn)
        q = np.array([*(np.asarray(o.axis_xy) + (r - p["wall"] / 2) * np.array([c * d[0] - s * d[1],
                                                                             s * d[0] + c * d[1]])), z])
        return any(hull.find_simplex(q[None])[0] >= 0 for hull in hulls)

    top = p["spout_height"] + p["spout_r0"] * (1.1 + 1.4 * np.sin(p["spout_angle"])) + 0.004
    above = np.linspace(top, 0.95 * p["height"], 4) if top < 0.95 * p["height"] else []
    assert all(in_wall(z) for z in above), [round(z, 3) for z in above if not in_wall(z)]
    aside = 2.5 * p["spout_r0"] / p["radius_bottom"]
    assert in_wall(p["spout_height"], aside) and in_wall(p["spout_height"], -aside)
    assert not in_wall(p["spout_height"]) and not in_wall(p["spout_height"] + 0.3 * p["spout_r0"])
