"""The three tasks with the scripted expert at every level; their success checks can fail, and say why."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from funcanon.objects import make_object
from funcanon.sim.cavity import Cavity, fraction_inside, pour_liquid
from funcanon.sim.tasks import Scene, put_in_success, run_episode, sample_scene, scene_categories, shortfall
from funcanon.sim.world import World


@pytest.mark.parametrize(("task", "level", "seed"), [
    ("put_in", "pose", 0), ("put_in", "instance", 1), ("put_in", "category", 2),
    ("pour", "pose", 0), ("pour", "instance", 2), ("pour", "category", 2),
    ("water", "pose", 0), ("water", "instance", 0), ("water", "category", 3),
    ("water", "instance", 1),  # a big can tilted in 1.5 s threw half its water past the pot; in 3 s it lands
])
def test_expert_solves_each_task_at_each_level(task: str, level: str, seed: int) -> None:
    r = run_episode(task, level, seed)
    assert r.subtask_success == [True, True] and r.success, r.instances


def test_levels_draw_their_instances() -> None:
    pose = run_episode("put_in", "pose", 5)
    assert pose.instances == {"object": ("can", 26), "receptacle": ("bowl", 6)}
    cat = run_episode("put_in", "category", 5, split="test")
    assert cat.instances["object"][0] == "apple" and cat.instances["receptacle"][0] == "basket"


def test_put_in_success_needs_the_object_inside_and_released() -> None:
    obj, rec = make_object("can", 26), make_object("bowl", 6)
    with World(seed=1) as w:
        w.add_object("can", obj, (0.0, -0.2))
        w.add_object("bowl", rec, (0.1, 0.15))
        w.step(120)
        assert not put_in_success(w, "can", "bowl", rec)  # on the table beside it
        assert shortfall(w, Scene("put_in", {"object": obj, "receptacle": rec})) == \
            "the can came to rest outside the bowl"


def test_pour_success_counts_particles_in_the_target() -> None:
    mug, bowl = make_object("mug", 0), make_object("bowl", 6)
    with World(seed=2) as w:
        w.add_object("mug", mug, (0.0, -0.2))
        w.add_object("bowl", bowl, (0.1, 0.15))
        pour_liquid(w, "mug", mug, 12)
        w.step(240)
        assert fraction_inside(w, "mug", Cavity.of(mug)) == 1.0
        assert fraction_inside(w, "bowl", Cavity.of(bowl)) == 0.0  # nothing poured yet
        assert shortfall(w, Scene("pour", {"actor": mug, "target": bowl})) == \
            "0% of the liquid reached the bowl (60% needed), 100% stayed in the mug"


def test_unknown_task_or_level_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown task"):
        run_episode("juggle")
    with pytest.raises(ValueError, match="unknown level"):
        run_episode("pour", "galaxy")


def test_deterministic_episode() -> None:
    a, b = run_episode("put_in", "pose", 7), run_episode("put_in", "pose", 7)
    assert a.sim_steps == b.sim_steps and a.subtask_success == b.subtask_success
    assert np.isfinite(a.seconds)


def test_an_episode_can_be_watched(tmp_path: Path) -> None:
    from PIL import Image

    r = run_episode("pour", "pose", 2, record=tmp_path / "ep.gif")
    gif = Image.open(tmp_path / "ep.gif")
    assert r.success and gif.n_frames >= 20 and gif.size == (320, 240)
    first = np.asarray(gif.convert("RGB")).astype(int)
    gif.seek(gif.n_frames - 1)
    assert np.abs(np.asarray(gif.convert("RGB")).astype(int) - first).mean() > 1  # the scene changed


def test_demonstration_is_recorded_and_segmented(tmp_path: Path) -> None:
    from funcanon.decompose.segment import segment
    from funcanon.demonstration import Demonstration

    r = run_episode("put_in", "pose", 4, demo=True)
    demo = r.demonstration
    assert demo is not None and demo.hz >= 10 and len(demo) > 30
    assert set(demo.scene) == {"can", "bowl"} and len(demo.scene["can"]["mesh_sha256"]) == 64
    dt = np.diff(demo.times)
    assert np.allclose(dt, dt[0]) and dt[0] <= 0.1 + 1e-9  # 10 Hz or more (times are sums of float steps)
    again = Demonstration.load(demo.save(tmp_path / "d.npz"))
    steps = [(s.step.action, s.step.actor, s.step.object) for s in segment(again)]
    assert steps == [("grasp", "robot gripper", "can"), ("place", "can", "bowl")]
    seg = segment(again)
    assert seg[0].end == seg[1].start and again.held[seg[1].start] == "can"


def test_a_pour_demonstration_segments_into_grasp_then_pour() -> None:
    from funcanon.decompose.segment import segment

    r = run_episode("pour", "pose", 3, demo=True)
    assert r.success and r.demonstration is not None
    steps = [(s.step.action, s.step.actor, s.step.object) for s in segment(r.demonstration)]
    assert steps == [("grasp", "robot gripper", "mug"), ("pour", "mug", "bowl")]


def test_a_scene_takes_the_categories_named_per_role() -> None:
    usual = sample_scene("pour", "instance", "test", np.random.default_rng(4))
    named = sample_scene("pour", "instance", "test", np.random.default_rng(4), {"actor": usual.name("actor")})
    assert {r: (o.category, o.seed) for r, o in named.objects.items()} == \
        {r: (o.category, o.seed) for r, o in usual.objects.items()}  # naming the usual category draws the same
    scene = sample_scene("pour", "pose", "test", np.random.default_rng(0), {"actor": "kettle", "target": "cup"})
    assert (scene.name("actor"), scene.name("target")) == ("kettle", "cup")
    with pytest.raises(ValueError, match="unknown category 'spaceship'"):
        sample_scene("pour", "pose", "test", np.random.default_rng(0), {"actor": "spaceship"})
    with pytest.raises(ValueError, match="no role receptacle"):
        sample_scene("pour", "pose", "test", np.random.default_rng(0), {"receptacle": "bowl"})
    with pytest.raises(ValueError, match="different categories"):
        sample_scene("pour", "pose", "test", np.random.default_rng(0), {"actor": "cup", "target": "cup"})


def test_the_expert_runs_on_the_categories_named_and_pours_the_kettle_into_the_cup() -> None:
    r = run_episode("pour", "pose", 0, categories={"actor": "kettle", "target": "cup"})  # the stack's scene
    assert r.instances == {"actor": ("kettle", 0), "target": ("cup", 0)}
    assert r.success and r.subtask_success == [True, True]


def step(action: str, actor: str, obj: str) -> dict[str, str]:
    return {"action": action, "actor": actor, "object": obj}


def test_the_sim_scene_holds_the_objects_the_instruction_names() -> None:
    pour = [step("grasp", "robot gripper", "kettle"), step("pour", "kettle", "cup")]
    assert scene_categories("pour", pour) == {"actor": "kettle", "target": "cup"}
    place = [step("grasp", "robot gripper", "can"), step("place", "can", "bowl")]
    assert scene_categories("put_in", place) == {"object": "can", "receptacle": "bowl"}
    unknown = [step("grasp", "robot gripper", "jug"), step("pour", "jug", "cup")]
    assert scene_categories("pour", unknown) == {"target": "cup"}  # no jug in the sim: the level draws the actor
