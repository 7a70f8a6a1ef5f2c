"""A user's mesh in the sim: its cavity found from the geometry alone matches the one the procedural labels give,
it holds liquid, solid objects have no cavity, millimetre files are refused, and V-HACD keeps its pieces."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from funcanon.objects import MeshError, make_object
from funcanon.sim.cavity import Cavity, fraction_inside, pour_liquid
from funcanon.sim.user_objects import user_object
from funcanon.sim.world import World, convex_pieces

SCANS = Path(__file__).resolve().parents[2].parent / "shared" / "meshes" / "ycb_scans"


def exported(tmp_path: Path, category: str, seed: int) -> Path:
    """A procedural instance written as a bare mesh file: no labels travel with it."""
    path = tmp_path / f"{category.replace(' ', '_')}.obj"
    make_object(category, seed).mesh.export(path)
    return path


@pytest.mark.parametrize(("category", "seed"), [("kettle", 3), ("cup", 2), ("mug", 1), ("bowl", 0)])
def test_the_cavity_of_a_users_mesh_matches_the_labelled_one(tmp_path: Path, category: str, seed: int) -> None:
    truth = Cavity.of(make_object(category, seed))
    found = Cavity.of(user_object(exported(tmp_path, category, seed), category))
    assert np.allclose(found.center, truth.center, atol=0.003)
    assert abs(found.floor - truth.floor) < 0.004 and abs(found.top - truth.top) < 0.002
    z = np.linspace(truth.floor, truth.top, 9)[1:-1]
    assert np.abs(np.interp(z, found.z, found.radius) - np.interp(z, truth.z, truth.radius)).max() < 0.004


def test_a_solid_mesh_has_no_cavity(tmp_path: Path) -> None:
    can = user_object(exported(tmp_path, "can", 0), "can")
    assert not (can.labels == "interior").any()
    with pytest.raises(ValueError, match="no cavity"):
        Cavity.of(can)


def test_a_users_kettle_holds_its_liquid(tmp_path: Path) -> None:
    kettle = user_object(exported(tmp_path, "kettle", 3), "kettle")
    with World(0) as w:
        w.add_object("kettle", kettle, (0.05, 0.0))
        cavity = pour_liquid(w, "kettle", kettle, 12)
        w.step(240)
        assert fraction_inside(w, "kettle", cavity) >= 0.9


def test_a_closed_single_surface_cup_is_opened_at_its_top_and_holds_liquid(tmp_path: Path) -> None:
    """A container's mesh closed across its top and without wall thickness (a scan that filled its opening, a
    modelled cup of one surface): opened at its top cap, it holds the liquid in its collision wall."""
    path = tmp_path / "cup.obj"
    closed = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=48)
    closed.apply_translation([0.0, 0.0, 0.05])
    closed.export(path)
    cup = user_object(path, "cup")
    cavity = Cavity.of(cup)
    assert len(cup.mesh.faces) < len(closed.faces) and abs(cavity.top - 0.1) < 0.005 and cavity.floor < 0.005
    with World(0) as w:
        w.add_object("cup", cup, (0.05, 0.0))
        pour_liquid(w, "cup", cup, 20)
        w.step(240)
        assert fraction_inside(w, "cup", cavity) >= 0.9


def test_a_closed_solid_is_not_opened(tmp_path: Path) -> None:
    path = tmp_path / "brick.obj"
    trimesh.creation.box(extents=[0.05, 0.05, 0.08]).export(path)
    brick = user_object(path, "box")  # not a container: its top is its top
    assert not (brick.labels == "interior").any() and len(brick.mesh.faces) == 12


@pytest.mark.skipif(not SCANS.is_dir(), reason="the real scans live in ../shared")
@pytest.mark.parametrize(("folder", "category"), [("025_mug", "mug"), ("019_pitcher_base", "pitcher")])
def test_real_scans_hold_their_liquid(folder: str, category: str) -> None:
    """The YCB mug is an open scan, the pitcher one closed across its opening: both hold 20 particles."""
    obj = user_object(SCANS / folder / "textured.obj", category)
    cavity = Cavity.of(obj)
    assert cavity.top > 0.9 * obj.mesh.bounds[1, 2]
    with World(0) as w:
        w.add_object(category, obj, (0.05, 0.0))
        pour_liquid(w, category, obj, 20)
        w.step(240)
        assert fraction_inside(w, category, cavity) >= 0.9


def test_a_millimetre_mesh_and_an_unknown_category_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "big.obj"
    trimesh.creation.box(extents=[80.0, 80.0, 120.0]).export(path)
    with pytest.raises(MeshError, match="metres"):
        user_object(path, "box")
    with pytest.raises(ValueError, match="unknown category"):
        user_object(exported(tmp_path, "cup", 0), "spaceship")


def test_vhacd_pieces_are_kept_apart() -> None:
    """Regression: the pieces V-HACD wrote were read back as one mesh and their hull filled the mug."""
    pieces = convex_pieces(make_object("mug", 1).mesh)
    assert len(pieces) > 4 and all(p.is_convex for p in pieces)
