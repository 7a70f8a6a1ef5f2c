"""Where a pour's liquid leaves: through a spout's outlet on spouted vessels, over the rim on the others."""

from __future__ import annotations

import numpy as np
import pytest

from funcanon.objects import make_object
from funcanon.sim.experts import pour_expert
from funcanon.sim.stream import StreamLog, tilt_deg
from funcanon.sim.tasks import Scene, build_world, succeeded


def _pour(category: str) -> tuple[StreamLog, bool]:
    actor, target = make_object(category, 0), make_object("bowl", 6)
    scene = Scene("pour", {"actor": actor, "target": target})
    with build_world(scene, 0, np.random.default_rng(0)) as world:
        log = StreamLog(category, actor).attach(world)
        held = pour_expert(world, category, actor, "bowl", target)
        return log, held and succeeded(world, scene)


@pytest.mark.parametrize("category", [
    pytest.param("teapot", marks=pytest.mark.xfail(strict=True, reason="a known leak: teapot 0 loses 7 of 20 "
                                                   "particles at its spout's root (92-93 mm from the outlet)")),
    "watering can", "kettle"])
def test_a_spouted_vessel_pours_through_its_outlet(category: str) -> None:
    log, ok = _pour(category)
    actor = make_object(category, 0)
    d = np.linalg.norm(log.exit_points() - actor.outlet, axis=1)
    assert ok and len(d) >= 12 and np.median(d) < 0.015, (ok, len(d), np.round(d * 1000))
    assert log.tilt_when(0.6) is not None and log.tilt_when(0.6) < log.deepest_tilt() + 1e-9


def test_a_mug_pours_over_its_rim() -> None:
    log, ok = _pour("mug")
    mug = make_object("mug", 0)
    exits = log.exit_points()
    assert ok and len(exits) >= 12
    assert np.median(exits[:, 2]) > 0.8 * mug.mesh.bounds[1, 2]  # over the top of the wall, not through it


def test_tilt_is_measured_from_the_vertical() -> None:
    from scipy.spatial.transform import Rotation

    assert tilt_deg(np.array([0.0, 0.0, 0.0, 1.0])) == pytest.approx(0.0)
    assert tilt_deg(Rotation.from_euler("x", 100, degrees=True).as_quat()) == pytest.approx(100.0)
    assert tilt_deg(Rotation.from_euler("z", 50, degrees=True).as_quat()) == pytest.approx(0.0, abs=1e-6)
