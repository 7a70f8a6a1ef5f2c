"""Scene grounding: exact, lemma, then MiniLM similarity (the real offline model)."""

from __future__ import annotations

import pytest

from funcanon.decompose import DecomposeError, decompose
from funcanon.decompose.grounding import SceneGrounder


def test_exact_and_lemma_match_need_no_model() -> None:
    g = SceneGrounder(["Red Cup", "apple"])
    assert g("red cup") == "red cup"
    assert g("apples") == "apple"
    assert g("red  cups") == "red cup"


def test_kettle_finds_the_teapot() -> None:
    plan = decompose("pour water from the kettle into the mug", scene_objects=["teapot", "cup", "bowl"])
    assert [(s.action, s.actor, s.object) for s in plan.steps] == [
        ("grasp", "robot gripper", "teapot"), ("pour", "teapot", "cup")]


def test_held_state_uses_grounded_names() -> None:
    plan = decompose("pick up the mug and pour it into the bowl", scene_objects=["cup", "bowl"])
    assert [s.action for s in plan.steps] == ["grasp", "pour"]


def test_no_match_lists_the_candidates() -> None:
    with pytest.raises(DecomposeError, match=r"'banana' matches no scene object \(candidates: teapot, cup\)"):
        decompose("pick up the banana", scene_objects=["teapot", "cup"])


def test_ambiguous_phrase_is_refused() -> None:
    with pytest.raises(DecomposeError, match="ambiguous"):
        SceneGrounder(["red cup", "blue cup"])("cup")


def test_empty_scene_name_is_refused() -> None:
    with pytest.raises(DecomposeError, match="non-empty"):
        SceneGrounder(["cup", " "])
