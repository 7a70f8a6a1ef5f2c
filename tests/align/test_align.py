"""Functional alignment on procedural objects with ground truth, on moved copies, and its error paths."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from funcanon.align import AlignError, align, align_detailed, align_pair
from funcanon.geometry import wrap
from funcanon.objects import load_mesh, make_object, normalize
from tests.align import foreign

YCB = Path(__file__).resolve().parents[2].parent / "shared" / "meshes" / "ycb"


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


@pytest.mark.parametrize(("category", "verb", "role", "part"), [
    ("mug", "grasp", "passive", "handle"),
    ("kettle", "pour", "active", "spout"),
    ("watering can", "water", "active", "spout"),
    ("teapot", "grasp", "passive", "handle"),
])
def test_asymmetric_parts_are_found_with_their_heading(category: str, verb: str, role: str, part: str) -> None:
    for seed in (1, 2):
        obj = make_object(category, seed)
        a = align_detailed(normalize(obj.mesh.copy(), f"{category}{seed}"), verb, role, category)
        gt = obj.labels[a.surface.faces] == part
        assert a.frame.part == part
        assert iou(gt, a.accepted) > 0.6
        gt_v = a.surface.points[gt].mean(axis=0)
        gt_yaw = np.arctan2(gt_v[1] - obj.axis_xy[1], gt_v[0] - obj.axis_xy[0])
        assert abs(np.degrees(wrap(a.yaw_norm - gt_yaw))) < 10
        assert not a.frame.symmetric


@pytest.mark.parametrize(("category", "verb"), [("kettle", "pour"), ("teapot", "pour"), ("watering can", "water")])
def test_a_pour_through_a_spout_has_its_frame_at_the_outlet(category: str, verb: str) -> None:
    """Where the liquid leaves (the centre of the tip's opening), not the mean of the whole spout."""
    for seed in (0, 3):
        obj = make_object(category, seed)
        a = align_detailed(normalize(obj.mesh.copy(), f"{category}{seed}"), verb, "active", category)
        spout_mean = a.surface.points[obj.labels[a.surface.faces] == "spout"].mean(axis=0)
        assert np.linalg.norm(a.point_norm - obj.outlet) < 0.008
        assert np.linalg.norm(spout_mean - obj.outlet) > 0.02  # the mean would have been far from it
        heading = np.arctan2(obj.outlet[1] - obj.axis_xy[1], obj.outlet[0] - obj.axis_xy[0])
        assert abs(np.degrees(wrap(a.yaw_norm - heading))) < 5


def test_opening_of_a_mug_takes_its_heading_from_the_handle() -> None:
    obj = make_object("mug", 5)
    f = align(normalize(obj.mesh.copy(), "mug5"), "pour", "passive", "mug")
    assert f.part == "opening" and not f.symmetric and f.heading_from == "handle"
    assert abs(np.degrees(wrap(f.yaw - obj.yaw_convention))) < 10


def test_round_cup_opening_is_symmetric() -> None:
    f = align(normalize(make_object("cup", 2).mesh.copy(), "cup2"), "insert", "passive", "cup")
    assert f.part == "opening" and f.symmetric


@pytest.mark.parametrize(("category", "verb", "role", "part"), [
    ("box", "stack", "passive", "top"), ("cupboard", "place", "passive", "shelf"),
    ("bowl", "place", "passive", "interior"), ("can", "place", "active", "base"),
    ("apple", "grasp", "passive", "body"),
])
def test_other_parts(category: str, verb: str, role: str, part: str) -> None:
    obj = make_object(category, 0)
    a = align_detailed(normalize(obj.mesh.copy(), f"{category}0"), verb, role, category)
    assert a.frame.part == part
    gt = np.isin(obj.labels[a.surface.faces], obj.functional[f"{verb}/{role}"])
    assert iou(gt, a.accepted) > 0.6


@pytest.mark.parametrize("seed", [10, 11, 12, 13])
def test_a_baskets_place_frame_is_clear_of_its_handle(seed: int) -> None:
    # the interior's mean lies under the carrying handle, where a hand lowering an object hits the arch (it
    # pushed baskets 2-14 cm); v_o moves over the floor beside it, at the mean's height
    obj = make_object("basket", seed)
    a = align_detailed(normalize(obj.mesh.copy(), f"basket{seed}"), "place", "passive", "basket")
    handle = a.surface.points[obj.labels[a.surface.faces] == "handle", :2]
    mean = a.surface.points[a.accepted].mean(axis=0)
    assert np.linalg.norm(handle - mean[:2], axis=1).min() < 0.01
    assert np.linalg.norm(handle - a.point_norm[:2], axis=1).min() > 0.04
    assert a.point_norm[2] == pytest.approx(mean[2])
    floor = a.surface.points[a.accepted & (a.surface.normals[:, 2] > 0.8), :2]
    assert np.linalg.norm(floor - a.point_norm[:2], axis=1).min() < 0.005  # over the floor, not a wall
    assert not a.frame.symmetric and a.frame.heading_from == "functional_point"


@pytest.mark.parametrize(("category", "seed"), [("bowl", 6), ("plant pot", 0), ("plant pot", 1), ("cupboard", 0)])
def test_a_place_frame_nothing_overhangs_is_the_regions_mean(category: str, seed: int) -> None:
    # nothing overhangs a bowl's or a pot's floor, and a shelf is all overhung: their v_o stays the mean
    obj = make_object(category, seed)
    a = align_detailed(normalize(obj.mesh.copy(), f"{category}{seed}"), "place", "passive", category)
    np.testing.assert_array_equal(a.point_norm, a.surface.points[a.accepted].mean(axis=0))


@pytest.mark.parametrize("yaw_deg", [0.0, 73.0, -140.0])
def test_the_functional_point_moves_with_the_part(yaw_deg: float) -> None:
    base = make_object("kettle", 4).mesh
    ref = align(normalize(base.copy(), "ref"), "pour", "active")
    t = trimesh.transformations.rotation_matrix(np.radians(yaw_deg), [0, 0, 1])
    t[:3, 3] = [0.7, -1.3, 0.25]
    moved = base.copy()
    moved.apply_transform(t)
    f = align(normalize(moved, f"moved{yaw_deg}"), "pour", "active")
    expect = trimesh.transform_points(np.array([ref.functional_point]), t)[0]
    assert np.linalg.norm(np.array(f.functional_point) - expect) < 0.005
    assert abs(np.degrees(wrap(f.yaw - ref.yaw - np.radians(yaw_deg)))) < 5
    assert np.allclose(f.pose.position, f.functional_point)


def test_align_pair_is_the_difference_of_headings() -> None:
    a, b = make_object("mug", 1), make_object("mug", 2)
    yaw = align_pair(normalize(a.mesh.copy(), "a"), normalize(b.mesh.copy(), "b"), "grasp", "passive")
    assert abs(np.degrees(wrap(yaw - (b.yaw_convention - a.yaw_convention)))) < 10


def test_geom_only_frame() -> None:
    f = align(normalize(make_object("mug", 1).mesh.copy(), "g"), "grasp", "passive", mode="geom-only")
    assert f.mode == "geom-only" and f.part is None and not any(r.functional for r in f.regions)


@pytest.mark.parametrize(("kwargs", "reason"), [
    ({"action": "grasp", "role": "active"}, "gripper"),
    ({"action": "fly", "role": "passive"}, "no object region serves"),
    ({"action": "grasp", "role": "sideways"}, "unknown role"),
    ({"action": "grasp", "role": "passive", "mode": "magic"}, "unknown mode"),
    ({"action": "grasp", "role": "passive", "classifier": "oracle"}, "unknown classifier"),
    ({"action": "grasp", "role": "passive", "features": "sift"}, "unknown feature extractor"),
])
def test_errors(kwargs: dict[str, str], reason: str) -> None:
    with pytest.raises(AlignError, match=reason):
        align(normalize(make_object("cup", 0).mesh.copy(), "e"), **kwargs)  # type: ignore[arg-type]


def test_water_needs_a_spout() -> None:
    """A cup has no spout: not found, confidence 0, the footprint's frame, and every region says why not."""
    f = align(normalize(make_object("cup", 0).mesh.copy(), "c"), "water", "active")
    assert not f.found and f.part is None and f.confidence == 0.0 and f.fallback == "footprint"
    assert all(g.reason and not g.functional for g in f.regions)


def test_each_answer_says_how_sure_it_is() -> None:
    mug = align(normalize(make_object("mug", 1).mesh.copy(), "m1"), "grasp", "passive", "mug")
    assert mug.found and mug.part == "handle" and mug.fallback is None and mug.confidence >= 0.8
    apple = align(normalize(make_object("apple", 1).mesh.copy(), "a1"), "grasp", "passive", "apple")
    assert apple.found and apple.part == "body" and apple.fallback == "body"
    assert apple.confidence >= 0.5  # nothing sticks out of an apple: no handle was missed


FOREIGN = [
    ("teapot", "grasp", "passive", "handle", 25), ("teapot", "pour", "active", "outlet", 20),
    ("kettle", "grasp", "passive", "handle", 25), ("kettle", "water", "active", "outlet", 20),
    ("mug apart", "grasp", "passive", "handle", 25), ("scanned teapot", "pour", "active", "outlet", 20),
    ("scanned teapot", "grasp", "passive", "handle", 25), ("Y-up teapot", "pour", "active", "outlet", 20),
    ("Y-up teapot", "grasp", "passive", "handle", 25), ("jug", "pour", "active", "outlet", 20),
]


FOREIGN_MESHES = {"teapot": (foreign.teapot, "z"), "kettle": (foreign.kettle, "z"),
                  "mug apart": (lambda: foreign.mug_shells(gap=0.002), "z"),
                  "scanned teapot": (lambda: foreign.scanned(foreign.teapot()), "z"),
                  "Y-up teapot": (lambda: foreign.y_up(foreign.teapot()), "y"), "jug": (foreign.jug, "z")}


def _foreign(name: str) -> tuple[foreign.Foreign, str]:
    build, up = FOREIGN_MESHES[name]
    return build(), up


@pytest.mark.parametrize(("name", "verb", "role", "part", "tolerance_mm"), FOREIGN)
def test_meshes_made_the_way_other_tools_make_them(name: str, verb: str, role: str, part: str,
                                                   tolerance_mm: float) -> None:
    """Surfaces without thickness or bottom, parts overlapping as a soup, shells apart, scan noise and holes, a
    Y-up file given as such: the part is found, sure, and its point within the issue's tolerance."""
    obj, up = _foreign(name)
    f = align(obj.mesh, verb, role, up=up)
    assert f.found and f.part == ("spout" if part == "outlet" else part) and f.confidence >= 0.5
    assert np.linalg.norm(np.array(f.functional_point) - obj.parts[part]) * 1000 < tolerance_mm


@pytest.mark.parametrize(("mesh", "reason"), [
    (trimesh.creation.box([0.3, 0.2, 0.002]), "nothing on this mesh stands up"),
    (trimesh.util.concatenate([trimesh.creation.cylinder(0.0005, 0.2).apply_translation([x, y, 0.1])
                               for x, y in ((0, 0), (0.15, 0), (0, 0.15))]), "encloses no volume"),
])
def test_a_mesh_that_cannot_be_recognised_is_refused_with_the_reason(mesh: trimesh.Trimesh, reason: str) -> None:
    with pytest.raises(AlignError, match=reason):
        align(mesh, "grasp", "passive")


@pytest.mark.skipif(not YCB.is_dir(), reason="../shared/meshes/ycb is not here")
def test_real_meshes_nobody_hand_picked() -> None:
    path = YCB / "YcbCrackerBox" / "textured_simple_reoriented.obj"
    box = align(load_mesh(path), "stack", "passive")
    assert box.part == "top"
    z_top = trimesh.load(path, force="mesh").bounds[1, 2]  # in the file's coordinates, as the frame is
    assert abs(box.functional_point[2] - z_top) < 0.01
    bottle = align(load_mesh(YCB / "YcbMustardBottle" / "textured_simple_reoriented.obj"), "grasp", "passive")
    assert bottle.part == "body"
