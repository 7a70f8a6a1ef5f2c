"""The augmented data set: transfer validated by replay in the sim, the files it writes, resuming, and redoing
what is corrupt."""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from funcanon.datagen import (
    LIFT_M,
    Job,
    Settings,
    base_scene,
    derive,
    episode_arrays,
    frame_of,
    generate,
    knocked,
    share_files,
    source_task,
    summary,
    target_scene,
    transfer_episode,
    validate,
)
from funcanon.geometry import matrix
from funcanon.sim.tasks import Scene, instance, run_episode, sample_scene


@pytest.fixture(scope="module")
def put_in_demo():  # type: ignore[no-untyped-def]
    r = run_episode("put_in", "pose", 1, split="train", demo=True)
    assert r.success and r.demonstration is not None
    return r.demonstration


def test_functional_transfer_replays_onto_another_instance(put_in_demo) -> None:  # type: ignore[no-untyped-def]
    scene = sample_scene("put_in", "instance", "train", np.random.default_rng(100))
    assert scene.objects["object"].seed != 26  # not the base instance
    r = transfer_episode(put_in_demo, base_scene("put_in"), scene, 100, "functional")
    assert r.success and r.subtask_success == [True, True] and r.residual < 0.01
    assert len(r.demonstration) > 20 and set(r.demonstration.scene) == {"can", "bowl"}


def test_a_failed_replay_is_reported_as_failed(put_in_demo) -> None:  # type: ignore[no-untyped-def]
    # a cookie is 8 mm thin: a can's grasp, carried over by the frames, closes above it
    scene = sample_scene("put_in", "category", "train", np.random.default_rng(100))
    r = transfer_episode(put_in_demo, base_scene("put_in"), scene, 100, "functional")
    assert scene.objects["object"].category == "cookie"
    assert not r.success and r.subtask_success == [False, False]


def test_a_grasp_that_closed_above_a_thin_object_is_replayed_lowered(put_in_demo) -> None:  # type: ignore[no-untyped-def]
    scene = sample_scene("put_in", "category", "train", np.random.default_rng(100))
    r = transfer_episode(put_in_demo, base_scene("put_in"), scene, 100, "functional", aim=1)
    cookie = scene.objects["object"]
    assert r.replays == 2 and r.success and r.subtask_success == [True, True]
    # lowered by about the gap between the can's grip carried over and the expert's grip of the cookie
    assert 0.01 < r.lowered < 0.04 and r.lowered > float(cookie.mesh.bounds[1, 2])


def test_a_demonstration_that_knocks_its_receiving_object_is_not_kept(put_in_demo) -> None:  # type: ignore[no-untyped-def]
    scene = base_scene("put_in")
    assert knocked(put_in_demo, scene) is None  # the expert's put_in leaves the bowl where it stood
    pushed = copy.deepcopy(put_in_demo)
    frames = pushed.objects["bowl"]
    for k in range(len(frames) // 2, len(frames)):  # pushed 2 cm and tipped 20 degrees half way through
        turn = Rotation.from_euler("x", 20, degrees=True) * Rotation.from_quat(frames[k][3:])
        frames[k] = np.r_[frames[k][:3] + np.array([0.02, 0.0, 0.0]), turn.as_quat()]
    assert pushed.strayed("bowl") == pytest.approx((0.02, 20.0), abs=1e-3)
    assert knocked(pushed, scene) == "it knocked the bowl (20 mm, 20 degrees)"


def test_the_data_reads_a_bowl_the_same_however_it_stands(put_in_demo) -> None:  # type: ignore[no-untyped-def]
    scene = base_scene("put_in")
    turned = copy.deepcopy(put_in_demo)  # the bowl turned 1 rad about its opening's axis: no other bowl to a policy
    frame, turn = frame_of("bowl", scene.objects["receptacle"].seed, "place", "passive", "functional"), np.eye(4)
    turn[:3, :3] = Rotation.from_euler("z", 1.0).as_matrix()
    bodies = []
    for pose in turned.objects["bowl"]:
        body = matrix(pose[:3], pose[3:])
        axis = np.eye(4)
        axis[:3, 3] = (body @ frame.matrix)[:3, 3]
        moved = axis @ turn @ np.linalg.inv(axis) @ body
        bodies.append(np.r_[moved[:3, 3], Rotation.from_matrix(moved[:3, :3]).as_quat()])
    turned.objects["bowl"] = bodies
    a, b = episode_arrays(put_in_demo, scene, "functional"), episode_arrays(turned, scene, "functional")
    assert np.allclose(a["step1/relative"], b["step1/relative"], atol=1e-6)  # the place, in the bowl's frame
    assert not np.allclose(a["step1/object_world"], b["step1/object_world"])


@pytest.fixture(scope="module")
def water_demo():  # type: ignore[no-untyped-def]
    r = run_episode("water", "pose", 1000, split="train", demo=True)
    assert r.success and r.demonstration is not None
    return r.demonstration


def test_a_kettles_pour_starts_from_the_watering_cans_demonstration(water_demo) -> None:  # type: ignore[no-untyped-def]
    kettle_pour = Scene("pour", {"actor": instance("kettle", 3), "target": instance("bowl", 10)})
    assert source_task("pour", kettle_pour) == "water"
    assert source_task("pour", base_scene("pour")) == "pour"  # the mug pours from its own
    assert source_task("water", sample_scene("water", "category", "train", np.random.default_rng(0))) == "water"
    r = transfer_episode(water_demo, base_scene("water"), kettle_pour, 101, "functional", aim=2)
    assert r.success and r.subtask_success == [True, True] and r.replays <= 3  # landed, aimed again at most twice
    assert r.miss is not None
    steps = episode_arrays(r.demonstration, kettle_pour, "functional")
    assert [json.loads(str(steps[f"step{k}/meta"]))["verb"] for k in (0, 1)] == ["grasp", "pour"]
    assert json.loads(str(steps["step1/meta"]))["actor"] == "kettle"


def test_a_grasp_that_closed_above_a_handle_is_replayed_lowered(water_demo) -> None:  # type: ignore[no-untyped-def]
    # a teapot's handle rises about 3 cm less above its functional point than a watering can's: the can's pinch at
    # the top of its handle's arc, carried over by the frames, closes above the teapot's handle
    teapot = Scene("water", {"actor": instance("teapot", 13), "target": instance("plant pot", 14)})
    once = transfer_episode(water_demo, base_scene("water"), teapot, 0, "functional", aim=0)
    assert once.subtask_success == [False, False] and once.lowered == 0.0
    lowered = transfer_episode(water_demo, base_scene("water"), teapot, 0, "functional", aim=1)
    assert lowered.replays == 2 and lowered.subtask_success[0] and 0.015 < lowered.lowered < 0.05


@pytest.mark.xfail(strict=True, reason="since the liquid leaves through the spouts (issue 55) the frames alone put "
                   "this kettle's stream 1.0 cm from the cup's centre (was 5.4-5.9 cm), and the pour fails for another "
                   "reason: the test needs a scene whose first replay lands off the centre")
def test_a_pour_is_aimed_again_towards_the_centre_of_the_opening(water_demo) -> None:  # type: ignore[no-untyped-def]
    # a cup is narrower than the plant pot the watering can poured into: the frames alone put the stream off its
    # centre (5.4-5.9 cm on the machines it ran on, beside the cup altogether on another, whose physics rounds
    # differently), and on the way to the centre the hand that holds the kettle's handle comes down onto the cup's
    # rim and tips it over (on some machines already in the first replay): the replays after it are raised
    cup = Scene("pour", {"actor": instance("kettle", 0), "target": instance("cup", 0)})
    once = transfer_episode(water_demo, base_scene("water"), cup, 0, "functional", aim=0)
    assert once.replays == 1 and once.shift == [0.0, 0.0, 0.0] and once.miss is not None and np.hypot(*once.miss) > 0.02
    assert not once.success
    aimed = transfer_episode(water_demo, base_scene("water"), cup, 0, "functional", aim=2, centre_m=0.01)
    assert aimed.success and aimed.replays > 1 and np.hypot(*aimed.shift[:2]) > 0.01
    assert aimed.shift[2] == pytest.approx(LIFT_M) and knocked(aimed.demonstration, cup) is None  # raised clear
    assert aimed.miss is not None and np.hypot(*aimed.miss) < np.hypot(*once.miss) / 2


def test_monolithic_keeps_the_task_as_one_step(put_in_demo) -> None:  # type: ignore[no-untyped-def]
    scene = base_scene("put_in")
    steps = episode_arrays(put_in_demo, scene, "functional")
    mono = episode_arrays(put_in_demo, scene, "functional", monolithic=True)
    assert [json.loads(str(steps[f"step{k}/meta"]))["verb"] for k in (0, 1)] == ["grasp", "place"]
    assert not any(k.startswith("step1/") for k in mono)
    meta = json.loads(str(mono["step0/meta"]))
    assert meta["verb"] == "place" and meta["actor"] == "robot gripper" and meta["object"] == "bowl"
    assert mono["step0/relative"].shape == (len(put_in_demo), 9)
    assert np.allclose(mono["step0/progress"][[0, -1]], [0.0, 1.0])


def test_generate_writes_resumes_and_redoes_a_corrupt_episode(tmp_path: Path) -> None:
    settings = Settings(["put_in"], base_demos=1, per_demo=1, split="train", frames="functional", monolithic=False,
                        seed=0)
    index = generate(settings, tmp_path, workers=1)
    assert len(index["jobs"]) == 3 and summary(index)["episodes"] >= 2
    for key, e in index["jobs"].items():  # a job's scene can be made again from the index, for a rerun on it
        scene, _ = target_scene(Settings.from_dict(index["settings"]), Job(e["task"], e["base"], e["level"],
                                                                             e["copy"]))
        assert {r: [o.category, o.seed] for r, o in scene.objects.items()} == e["instances"], key
    done = {k: e for k, e in index["jobs"].items() if e["file"]}
    files = {k: tmp_path / e["file"] for k, e in done.items()}
    for path in files.values():
        with np.load(path) as z:
            assert z["step0/relative"].shape[1] == 9 and z["step1/ee"].shape[1] == 7
            assert json.loads(str(z["step1/meta"]))["verb"] == "place"
    meshes = list((tmp_path / "meshes").glob("*.npz"))
    assert len(meshes) >= 2
    with np.load(meshes[0]) as z:
        assert z["points"].shape == (1024, 3) and any(k.startswith("frame/") for k in z.files)
        mask = next(z[k] for k in z.files if k.startswith("mask/"))
        assert 0 < mask.sum() < len(mask)
    # nothing to do on a second run; a truncated episode is found and done again
    stamps = {k: p.stat().st_mtime_ns for k, p in files.items()}
    assert generate(settings, tmp_path, workers=1) == index
    broken = "put_in/pose/0000-00"
    files[broken].write_bytes(files[broken].read_bytes()[:100])
    again = generate(settings, tmp_path, workers=1)
    assert again["jobs"][broken]["sha256"] == index["jobs"][broken]["sha256"]  # deterministic: the same file
    with np.load(files[broken]) as z:
        assert "step0/relative" in z.files
    for k, p in files.items():
        if k != broken:
            assert p.stat().st_mtime_ns == stamps[k]


def test_a_monolithic_data_set_derived_from_the_replays_is_the_one_generated(tmp_path: Path) -> None:
    steps = Settings(["put_in"], base_demos=1, per_demo=1, split="train", frames="functional", monolithic=False,
                     seed=0)
    generate(steps, tmp_path / "steps", workers=1)
    derived = derive(tmp_path / "steps", tmp_path / "derived", monolithic=True)
    share_files(tmp_path / "steps" / "base", tmp_path / "made" / "base")  # the expert's demonstration, not the replays
    made = generate(replace(steps, monolithic=True), tmp_path / "made", workers=1)  # runs the replays again
    assert derived["settings"] == made["settings"] and derived["jobs"].keys() == made["jobs"].keys()
    assert sum(bool(e["file"]) for e in made["jobs"].values()) >= 2
    for key, e in made["jobs"].items():
        d = derived["jobs"][key]
        assert (d["success"], d["file"]) == (e["success"], e["file"]), key
        if e["file"]:
            with np.load(tmp_path / "made" / e["file"]) as a, np.load(tmp_path / "derived" / d["file"]) as b:
                assert a.files == b.files and not any(k.startswith("step1/") for k in a.files)
                for k in a.files:
                    assert np.array_equal(a[k], b[k]), (key, k)
    # the derived set is a finished data set of those settings: generating it does nothing more
    assert generate(replace(steps, monolithic=True), tmp_path / "derived", workers=1) == derived
    assert sorted(p.name for p in (tmp_path / "derived" / "meshes").iterdir()) == \
        sorted(p.name for p in (tmp_path / "made" / "meshes").iterdir())
    kept = next(e["demo"] for e in made["jobs"].values() if e["file"] and e["level"] != "pose")
    (tmp_path / "steps" / kept).unlink()  # a replay lost: said, not a crash
    with pytest.raises(ValueError, match="cannot be read"):
        derive(tmp_path / "steps", tmp_path / "again", monolithic=True)


def test_derive_refuses_what_it_cannot_derive_from(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no data set"):
        derive(tmp_path / "nothing", tmp_path / "out", monolithic=True)
    settings = Settings(["put_in"], base_demos=1, per_demo=0, split="train", frames="functional", monolithic=False,
                        seed=0)
    index = {"settings": settings.as_dict(), "jobs": {}}
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "index.json").write_text(json.dumps(index))
    with pytest.raises(ValueError, match="not finished"):
        derive(tmp_path / "src", tmp_path / "out", monolithic=True)
    index["jobs"]["put_in/pose/0000-00"] = {"task": "put_in", "level": "pose", "base": 0, "copy": 0, "success": True,
                                            "file": "episodes/put_in/pose/0000-00.npz"}  # made before replays were kept
    (tmp_path / "src" / "index.json").write_text(json.dumps(index))
    with pytest.raises(ValueError, match="predates kept replays"):
        derive(tmp_path / "src", tmp_path / "out", monolithic=True)
    (tmp_path / "src" / "index.json").write_text(json.dumps({**index, "settings": {**index["settings"],
                                                                                   "format_version": 1}}))
    with pytest.raises(ValueError, match="another data format"):
        derive(tmp_path / "src", tmp_path / "out", monolithic=True)


def test_other_settings_in_the_same_directory_are_refused(tmp_path: Path) -> None:
    (tmp_path / "index.json").write_text(json.dumps({"settings": {"tasks": ["pour"]}, "jobs": {}}))
    with pytest.raises(ValueError, match="other settings"):
        generate(Settings(["put_in"], 1, 0, "train", "functional", False, 0), tmp_path, workers=1)


def test_a_pushed_data_set_marks_its_pushes_and_keeps_the_unpushed_base(tmp_path: Path) -> None:
    settings = Settings(["put_in"], base_demos=1, per_demo=1, split="train", frames="functional", monolithic=False,
                        seed=0, push_m=0.02, push_deg=4.0)
    index = generate(settings, tmp_path, workers=1)
    kept = [e for e in index["jobs"].values() if e["file"]]
    assert kept and all(e["success"] for e in kept)
    marked = 0
    for e in kept:
        with np.load(tmp_path / e["file"]) as z:
            assert z["step0/pushed"].shape == z["step0/progress"].shape
            marked += int(z["step0/pushed"].sum() + z["step1/pushed"].sum())
    assert marked > 0
    base = next((tmp_path / "base").glob("put_in-*.npz"))  # what transfers start from was recorded unpushed
    with np.load(base) as z:
        assert not z["pushed"].any()


def test_base_categories_demonstrate_the_pairing_named(tmp_path: Path) -> None:
    """A deployment's own task demonstrated: the stack's kettle -> cup, the expert on kettle 0 and cup 0."""
    settings = Settings(["pour"], 1, 0, "train", "functional", False, 7,
                        base_categories={"actor": "kettle", "target": "cup"})
    assert base_scene("pour", settings.base_categories).objects["actor"].category == "kettle"
    assert base_scene("pour").objects["actor"].category == "mug"  # the task's own base instances otherwise
    scene, _ = target_scene(settings, Job("pour", 0, "pose", 0))
    assert {r: (o.category, o.seed) for r, o in scene.objects.items()} == {"actor": ("kettle", 0), "target": ("cup", 0)}
    assert source_task("pour", scene, settings.base_categories) == "pour"  # its own kettle's pours, not a can's
    index = generate(settings, tmp_path, workers=1)
    entry = index["jobs"]["pour/pose/0000-00"]
    assert entry["success"] and entry["instances"] == {"actor": ["kettle", 0], "target": ["cup", 0]}
    with np.load(tmp_path / entry["file"]) as z:
        verbs = [json.loads(str(z[f"step{k}/meta"]))["verb"] for k in range(2)]
        pour = json.loads(str(z["step1/meta"]))
    assert verbs == ["grasp", "pour"] and (pour["actor_category"], pour["object_category"]) == ("kettle", "cup")
    assert settings.made(json.loads((tmp_path / "index.json").read_text()))
    with pytest.raises(ValueError, match="no role"):
        validate(replace(settings, tasks=["put_in"]))
    with pytest.raises(ValueError, match="unknown category"):
        validate(replace(settings, base_categories={"actor": "samovar"}))


def test_an_index_from_before_a_setting_was_added_still_matches(tmp_path: Path) -> None:
    settings = Settings(["put_in"], 1, 0, "train", "functional", False, 0)
    old = {k: v for k, v in settings.as_dict().items() if k not in ("push_m", "push_deg", "base_categories")}
    assert settings.made({"settings": old})
    assert not Settings(["put_in"], 1, 0, "train", "functional", False, 0, push_m=0.02).made({"settings": old})
    assert not settings.made({"settings": {**old, "format_version": 1}})
    assert not settings.made({"settings": {**old, "colour": "red"}})


@pytest.mark.parametrize(("args", "needle"), [
    (["--tasks", "juggle"], "unknown task"), (["--frames", "magic"], "unknown frames"),
    (["--split", "dev"], "unknown split"), (["--push-mm", "-1"], "push-mm"),
    (["--base-categories", "kettle"], "ROLE=CATEGORY"), (["--tasks", "pour", "--base-categories", "cook=kettle"],
                                                          "no role cook"),
])
def test_cli_refuses_bad_input_in_one_line(tmp_path: Path, args: list[str], needle: str) -> None:
    cli = Path(sys.executable).with_name("funcanon")
    p = subprocess.run([str(cli), "datagen", "--out", str(tmp_path / "d"), *args], capture_output=True, text=True,
                       timeout=120, env={**os.environ, "PYTHONWARNINGS": "ignore"})
    assert p.returncode == 2 and needle in p.stderr and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
