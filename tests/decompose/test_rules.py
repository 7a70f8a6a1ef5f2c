"""The rules backend against every rule of the decomposition contract."""

from __future__ import annotations

import contextlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from funcanon.decompose import DecomposeError, decompose
from funcanon.decompose.lexicon import normalize_task
from funcanon.decompose.validate import plan_problems

G = "robot gripper"


def steps(text: str, **kw: object) -> list[tuple[str, str, str]]:
    plan = decompose(text, **kw)  # type: ignore[arg-type]
    assert [s.step for s in plan.steps] == list(range(1, len(plan.steps) + 1))
    assert plan_problems(plan.steps) == [], plan.steps
    return [(s.action, s.actor, s.object) for s in plan.steps]


def test_paper_example() -> None:
    plan = decompose("pour water from the teapot into the cup")
    assert plan.to_json_dict() == {
        "task": "pour water from the teapot into the cup",
        "steps": [
            {"step": 1, "action": "grasp", "actor": "robot gripper", "object": "teapot"},
            {"step": 2, "action": "pour", "actor": "teapot", "object": "cup"},
        ],
    }


def test_paper_appendix_example() -> None:
    plan = decompose("Stuck red cup into blue cup, then stuck green cup into blue cup.")
    assert plan.task == "stuck red cup into blue cup then stuck green cup into blue cup"
    assert [(s.action, s.actor, s.object) for s in plan.steps] == [
        ("grasp", G, "red cup"), ("insert", "red cup", "blue cup"),
        ("grasp", G, "green cup"), ("insert", "green cup", "blue cup"),
    ]


@pytest.mark.parametrize(
    ("text", "task"),
    [
        ("Pour water, from the Teapot; into the cup!", "pour water from the teapot into the cup"),
        ("  Put   the t-shirt in the basket.  ", "put the t-shirt in the basket"),
        ("Don't spill: pour the kettle into the mug?", "dont spill pour the kettle into the mug"),
    ],
)
def test_task_is_lowercased_without_punctuation(text: str, task: str) -> None:
    assert normalize_task(text) == task


@pytest.mark.parametrize(
    "text",
    ["grab the apple", "pick the apple", "pick up the apple", "pick the apple up", "take the apple",
     "hold the apple", "grasp the apple", "Please carefully pick up the apple.", "can you grab an apple"],
)
def test_grasp_synonyms(text: str) -> None:
    assert steps(text) == [("grasp", G, "apple")]


@pytest.mark.parametrize(
    "text",
    ["put the apple in the bowl", "place the apple into the bowl", "set the apple on the bowl",
     "move the apple into the bowl", "drop the apple into the bowl", "drop the apple in the bowl",
     "put the apple onto the bowl", "placing the apple in the bowl"],
)
def test_place_synonyms(text: str) -> None:
    assert steps(text) == [("grasp", G, "apple"), ("place", "apple", "bowl")]


@pytest.mark.parametrize("verb", ["insert", "stick", "stuck", "nest", "slot"])
def test_insert_synonyms(verb: str) -> None:
    assert steps(f"{verb} the peg into the hole") == [("grasp", G, "peg"), ("insert", "peg", "hole")]


@pytest.mark.parametrize(
    "text",
    ["pour water from the kettle into the cup", "pour from the kettle to the cup", "pour the kettle into the cup",
     "fill the cup from the kettle", "fill the cup with the kettle", "fill the cup with water from the kettle",
     "use the kettle to fill the cup", "use the kettle to pour water into the cup"],
)
def test_pour_patterns(text: str) -> None:
    assert steps(text) == [("grasp", G, "kettle"), ("pour", "kettle", "cup")]


@pytest.mark.parametrize(
    "text",
    ["water the plant with the watering can", "water the plant using the watering can",
     "use the watering can to water the plant"],
)
def test_water_patterns(text: str) -> None:
    assert steps(text) == [("grasp", G, "watering can"), ("water", "watering can", "plant")]


def test_stack_lift_push() -> None:
    assert steps("stack the red block on the blue block") == [("grasp", G, "red block"),
                                                              ("stack", "red block", "blue block")]
    assert steps("stack the red block on top of the blue block")[-1] == ("stack", "red block", "blue block")
    assert steps("lift the lid off the pot") == [("grasp", G, "lid"), ("lift", "lid", "pot")]
    assert steps("push the box with the stick") == [("grasp", G, "stick"), ("push", "stick", "box")]
    assert steps("push the toy car") == [("push", G, "toy car")]


def test_acting_object_is_grasped_first_but_an_explicit_grasp_is_not_repeated() -> None:
    assert steps("pick up the mug and put it on the shelf") == [("grasp", G, "mug"), ("place", "mug", "shelf")]
    assert steps("grasp the teapot, then pour water into the cup") == [("grasp", G, "teapot"),
                                                                       ("pour", "teapot", "cup")]
    assert steps("grab the cup and grab the cup") == [("grasp", G, "cup")]


def test_gripper_is_empty_after_place_insert_stack() -> None:
    assert steps("put the cup in the sink, then put the cup on the shelf") == [
        ("grasp", G, "cup"), ("place", "cup", "sink"), ("grasp", G, "cup"), ("place", "cup", "shelf")]
    assert steps("stack the red block on the b block then stack the red block on the c block").count(
        ("grasp", G, "red block")) == 2


def test_source_stays_in_gripper_after_pour_and_water() -> None:
    assert steps("pour from the pitcher into the glass, then pour from the pitcher into the bowl") == [
        ("grasp", G, "pitcher"), ("pour", "pitcher", "glass"), ("pour", "pitcher", "bowl")]
    assert steps("pour from the pitcher into the glass then pour into the bowl")[-1] == ("pour", "pitcher", "bowl")
    assert steps("water the rose with the can then water the tulip") == [
        ("grasp", G, "can"), ("water", "can", "rose"), ("water", "can", "tulip")]
    # after pouring, placing the source needs no new grasp
    assert steps("pour the kettle into the cup then put it on the stove") == [
        ("grasp", G, "kettle"), ("pour", "kettle", "cup"), ("place", "kettle", "stove")]


def test_pronouns_refer_to_the_last_manipulated_object() -> None:
    assert steps("grab the banana and drop it into the box") == [("grasp", G, "banana"), ("place", "banana", "box")]
    assert steps("pick up the apples and put them in the bowl")[-1] == ("place", "apples", "bowl")
    assert steps("pick up the bowl and put the apple in it") == [
        ("grasp", G, "bowl"), ("grasp", G, "apple"), ("place", "apple", "bowl")]
    with pytest.raises(DecomposeError, match="refers to nothing"):
        decompose("insert it into the box")


def test_verbless_clause_repeats_the_previous_verb() -> None:
    assert steps("put the apple in the bowl and the pear in the basket") == [
        ("grasp", G, "apple"), ("place", "apple", "bowl"), ("grasp", G, "pear"), ("place", "pear", "basket")]
    assert steps("stick the red cup in the blue cup then the green cup")[-1] == ("insert", "green cup", "blue cup")
    assert steps("pour from the kettle into the cup and the bowl") == [
        ("grasp", G, "kettle"), ("pour", "kettle", "cup"), ("pour", "kettle", "bowl")]
    assert steps("put the cup and the bowl in the sink") == [
        ("grasp", G, "cup"), ("place", "cup", "sink"), ("grasp", G, "bowl"), ("place", "bowl", "sink")]


@pytest.mark.parametrize(
    "text",
    ["pick up the cup then put it in the sink", "pick up the cup and then put it in the sink",
     "pick up the cup, after that put it in the sink", "pick up the cup; put it in the sink",
     "First pick up the cup, finally put it in the sink", "pick up the cup. Afterwards, put it in the sink"],
)
def test_clause_splitting(text: str) -> None:
    assert steps(text) == [("grasp", G, "cup"), ("place", "cup", "sink")]


@pytest.mark.parametrize(
    ("text", "obj"),
    [
        ("pick up the dolomiti bear", "dolomiti bear"),  # never seen: taken as written
        ("grab an instant noodle cup", "instant noodle cup"),
        ("take some red cups", "red cups"),
        ("pick up the mustard bottle", "mustard bottle"),
        ("pick up two apples", "apples"),
        ("can you please grab the Tomato Soup Can", "tomato soup can"),
        ("pick up the kettle's lid", "kettle lid"),
    ],
)
def test_objects_are_noun_phrases_as_written(text: str, obj: str) -> None:
    assert steps(text) == [("grasp", G, obj)]


def test_water_in_pour_is_the_liquid() -> None:
    assert steps("pour some water from the bottle into the glass") == [
        ("grasp", G, "bottle"), ("pour", "bottle", "glass")]
    with pytest.raises(DecomposeError, match="which container"):
        decompose("pour water into the cup")


def test_transport_and_defaults() -> None:
    assert steps("take the cup to the sink") == [("grasp", G, "cup"), ("place", "cup", "sink")]
    assert steps("pick up the cup from the table") == [("grasp", G, "cup")]
    assert steps("put the cup down") == [("grasp", G, "cup"), ("place", "cup", "table")]
    assert steps("put the mustard bottle next to the cracker box")[-1] == ("place", "mustard bottle", "cracker box")


@pytest.mark.parametrize(
    ("text", "match"),
    [("", "empty"), ("   ", "empty"), ("hello there", "no manipulation verb"), ("a" * 2001, "limit is 2000"),
     ("insert the peg", "where to insert"), ("water the plant", "what to water with")],
)
def test_bad_input_is_a_clear_error(text: str, match: str) -> None:
    with pytest.raises(DecomposeError, match=match):
        decompose(text)


def test_text_without_a_verb_around_a_real_clause_is_reported_not_lost() -> None:
    plan = decompose("hello robot, pick up the cup")
    assert [(s.action, s.object) for s in plan.steps] == [("grasp", "cup")]
    assert plan.warnings and "hello" in plan.warnings[0]


def test_unknown_backend() -> None:
    with pytest.raises(DecomposeError, match="unknown backend"):
        decompose("pick up the cup", backend="magic")


_WORDS = ["pick", "up", "put", "pour", "water", "fill", "from", "into", "in", "on", "the", "a", "it", "them", "and",
          "then", ",", "cup", "red", "kettle", "plant", "with", "use", "to", "stack", "push", "lift", "insert",
          "please", "bowl", "take", "after", "that", "off", "next", "drop", "can", "you", "some"]


@given(st.lists(st.sampled_from(_WORDS), min_size=1, max_size=14).map(" ".join))
@settings(max_examples=400, deadline=None)
def test_any_word_salad_gives_a_valid_plan_or_a_clear_error(text: str) -> None:
    try:
        plan = decompose(text)
    except DecomposeError as e:
        assert str(e) and "\n" not in str(e)
        return
    assert plan_problems(plan.steps) == []
    assert plan.task == normalize_task(text)


@given(st.text(max_size=300))
@settings(max_examples=300, deadline=None)
def test_arbitrary_text_never_crashes(text: str) -> None:
    with contextlib.suppress(DecomposeError):
        decompose(text)


def test_a_list_of_objects_shares_the_target() -> None:
    assert steps("Put the soup can, the mustard bottle and the cracker box in the cupboard.") == [
        ("grasp", G, "soup can"), ("place", "soup can", "cupboard"),
        ("grasp", G, "mustard bottle"), ("place", "mustard bottle", "cupboard"),
        ("grasp", G, "cracker box"), ("place", "cracker box", "cupboard")]


def test_liquid_in_a_container_names_the_source() -> None:
    assert steps("Pour the water in the teapot into the mug.") == [("grasp", G, "teapot"), ("pour", "teapot", "mug")]


def test_verbs_outside_the_primitives_are_reported_not_misread() -> None:
    plan = decompose("Put the cup into the microwave, then close the door.")
    assert [(s.action, s.actor, s.object) for s in plan.steps] == [("grasp", G, "cup"), ("place", "cup", "microwave")]
    assert "'close' is not one of the primitives" in plan.warnings[0]
    with pytest.raises(DecomposeError, match="no manipulation verb"):
        decompose("open the door")


def test_a_part_of_an_object_names_the_object() -> None:
    assert steps("Grasp the handle of the mug.") == [("grasp", G, "mug")]
    assert steps("pour the contents of the jug into the bowl")[-1] == ("pour", "jug", "bowl")
    assert steps("Place the cup upside down on the tray.")[-1] == ("place", "cup", "tray")
