"""One part, not an average: a knob is not a spout, a lip is found on a rim that has one and not on one that has
none, a handle too thick for the gripper is rejected, and a rival lowers the confidence."""

from __future__ import annotations

import numpy as np
import pytest

from funcanon.align import align_detailed
from funcanon.align.choice import Candidate, body_radius, choose, lip, off_body
from funcanon.align.surface import analyse
from funcanon.objects import make_object, normalize
from tests.align import foreign


def _error_mm(frame_point: list[float], expect: np.ndarray) -> float:
    return float(np.linalg.norm(np.array(frame_point) - expect) * 1000)


def test_a_teapots_knob_is_rejected_and_its_spout_chosen() -> None:
    pot = foreign.teapot()
    a = align_detailed(normalize(pot.mesh, "teapot"), "pour", "active", "teapot")
    assert a.frame.part == "spout" and a.frame.found and a.frame.confidence >= 0.5
    assert _error_mm(a.frame.functional_point, pot.parts["outlet"]) < 20  # the outlet, not the pot's middle
    reasons = [g.reason for g in a.frame.regions if g.reason]
    assert any("knob" in r for r in reasons)  # the knob's region says why it was not taken


def test_a_lip_is_the_spout_of_a_jug_and_a_plain_rim_has_none() -> None:
    jug = foreign.jug()
    a = align_detailed(normalize(jug.mesh, "jug"), "pour", "active")
    assert a.frame.part == "spout" and a.frame.fallback is None
    assert _error_mm(a.frame.functional_point, jug.parts["outlet"]) < 20
    plain = foreign.jug(lip=0.0)
    b = align_detailed(normalize(plain.mesh, "plain"), "pour", "active")
    assert b.frame.part == "opening" and b.frame.fallback == "opening"  # poured over the rim, as DESIGN.md says
    s = analyse(normalize(make_object("mug", 1).mesh.copy(), "m").mesh)
    assert lip(s, body_radius(s)) is None  # the handle's join is not a lip


def test_a_handle_too_thick_for_the_gripper_is_rejected() -> None:
    """A mug ten times life size: its handle is ~10 cm thick, more than the fingers open; the body stands in, and
    the answer is unsure because a handle-like piece was there."""
    mesh = make_object("mug", 2).mesh.copy()
    mesh.apply_scale(10.0)
    f = align_detailed(normalize(mesh, "big mug"), "grasp", "passive", "mug").frame
    assert f.part == "body" and f.fallback == "body" and f.confidence < 0.5
    assert any("wider than the gripper" in (g.reason or "") for g in f.regions)


def test_choose_keeps_the_best_and_says_why_the_rest_lost() -> None:
    n = 10
    a = Candidate("spout", np.eye(n, dtype=bool)[0], 3.0)
    b = Candidate("spout", np.eye(n, dtype=bool)[1], 1.0)
    c = Candidate("spout", np.eye(n, dtype=bool)[2], 9.0, reason="a knob")
    alone = choose([Candidate("spout", a.mask, 3.0)])
    pick = choose([a, b, c])
    assert pick.chosen is a and {id(x) for x in pick.rejected} == {id(b), id(c)}
    assert "another spout was chosen" in (b.reason or "") and c.reason == "a knob"
    assert pick.confidence < alone.confidence  # a rival a third as good costs a sixth of it
    assert choose([c]).chosen is None and choose([c]).confidence == 0.0


@pytest.mark.parametrize(("where", "expect"), [("handle", True), ("axis", False), ("above", True)])
def test_a_point_inside_the_body_is_not_off_it(where: str, expect: bool) -> None:
    obj = make_object("mug", 4)
    s = analyse(normalize(obj.mesh.copy(), "m4").mesh)
    r = body_radius(s)
    handle = s.points[s.component == next(iter(s.component_kind))].mean(axis=0)
    point = {"handle": handle, "axis": np.array([*s.axis_xy, 0.5 * s.body_top]),
             "above": np.array([*s.axis_xy, 1.1 * s.body_top])}[where]
    assert off_body(point, s, r) is expect
