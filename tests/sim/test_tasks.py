"""The put_in task and its scripted expert at pose level; the success check can fail."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from funcanon.objects import make_object
from funcanon.sim.tasks import BASE, put_in_success, run_put_in
from funcanon.sim.world import World


def test_expert_solves_put_in_at_pose_level() -> None:
    results = [run_put_in(seed) for seed in range(3)]
    assert all(r.subtask_success == [True, True] and r.success for r in results)
    assert len({r.sim_steps for r in results}) > 1  # different poses per seed, different episodes


def test_success_needs_the_object_inside_and_released() -> None:
    obj = make_object(*BASE["put_in"]["object"])
    rec = make_object(*BASE["put_in"]["receptacle"])
    with World(seed=1) as w:
        w.add_object(obj.category, obj, (0.0, -0.2))
        w.add_object(rec.category, rec, (0.1, 0.15))
        w.step(120)
        assert not put_in_success(w, obj.category, rec)  # on the table beside it


def test_deterministic_episode() -> None:
    a, b = run_put_in(7), run_put_in(7)
    assert a.sim_steps == b.sim_steps and a.subtask_success == b.subtask_success
    assert np.isfinite(a.seconds)


def test_an_episode_can_be_watched(tmp_path: Path) -> None:
    from PIL import Image

    r = run_put_in(2, record=tmp_path / "ep.gif")
    gif = Image.open(tmp_path / "ep.gif")
    assert r.success and gif.n_frames >= 20 and gif.size == (320, 240)
    first = np.asarray(gif.convert("RGB")).astype(int)
    gif.seek(gif.n_frames - 1)
    assert np.abs(np.asarray(gif.convert("RGB")).astype(int) - first).mean() > 1  # the scene changed


def test_demonstration_is_recorded_and_segmented(tmp_path: Path) -> None:
    from funcanon.decompose.segment import segment
    from funcanon.demo import Demonstration

    r = run_put_in(4, demo=True)
    demo = r.demonstration
    assert demo is not None and demo.hz >= 10 and len(demo) > 30
    assert set(demo.scene) == {"can", "bowl"} and len(demo.scene["can"]["mesh_sha256"]) == 64
    dt = np.diff(demo.times)
    assert np.allclose(dt, dt[0]) and dt[0] <= 0.1
    again = Demonstration.load(demo.save(tmp_path / "d.npz"))
    steps = [(s.step.action, s.step.actor, s.step.object) for s in segment(again)]
    assert steps == [("grasp", "robot gripper", "can"), ("place", "can", "bowl")]
    seg = segment(again)
    assert seg[0].end == seg[1].start and again.held[seg[1].start] == "can"
