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
