"""The `funcanon` console script: JSON on stdout, exit 2 and one line on stderr for bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

CLI = str(Path(sys.executable).parent / "funcanon")


def run(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([CLI, *args], capture_output=True, text=True, timeout=timeout)


def test_decompose_prints_the_plan() -> None:
    p = run("decompose", "pour water from the teapot into the cup")
    assert p.returncode == 0, p.stderr
    plan = json.loads(p.stdout)
    assert plan["task"] == "pour water from the teapot into the cup"
    assert [s["action"] for s in plan["steps"]] == ["grasp", "pour"]


def test_decompose_with_scene() -> None:
    p = run("decompose", "pour water from the kettle into the mug", "--scene", "teapot, cup")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["steps"][1] == {"step": 2, "action": "pour", "actor": "teapot", "object": "cup"}


@pytest.mark.parametrize(
    "args",
    [("decompose", ""), ("decompose", "hello there"), ("decompose", "pick up the cup", "--backend", "magic"),
     ("decompose", "pick up the banana", "--scene", "cup,bowl"), ("bench", "tables", "--methods", "magic"),
     ("bench", "tables", "--levels", "easy"), ("bench", "tables", "--ckpt", "funcanon"),
     ("bench", "tables", "--methods", "funcanon", "--ckpt", "funcanon=/no/such/model.pt"),
     ("bench", "tables", "--methods", "funcanon", "--ckpt", "monolithic=/no/such/model.pt"),
     ("train", "--data", "/no/such/data", "--out", "/tmp/funcanon-never", "--set", "wings=2"),
     ("train", "--data", "/no/such/data", "--out", "/tmp/funcanon-never", "--set", "down_dims=60"),
     ("train", "--data", "/no/such/data", "--out", "/tmp/funcanon-never"),
     # what the command line's parser refuses: a value out of its range, an unknown option, a missing one
     ("datagen", "--out", "/tmp/funcanon-never", "--per-demo", "-1"), ("eval", "--task", "pour", "--wings", "2"),
     ("eval", "--task", "pour", "--filter-window", "0"),
     ("train", "--out", "/tmp/funcanon-never"), ("bench", "gateway", "--scenes", "seven"),
     ("bench", "gateway", "--scenes", "9-0")],
)
def test_bad_input_exits_2_with_one_line(args: tuple[str, ...]) -> None:
    p = run(*args)
    assert p.returncode == 2
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in p.stderr
    assert p.stdout == ""


def test_demo_runs() -> None:
    p = run("demo", timeout=900)  # about a minute here; CI's machine has taken over two
    assert p.returncode == 0, p.stderr
    assert "grasp(robot gripper, teapot)" in p.stdout
    assert "FuncDiffuser, closed loop" in p.stdout and "pour, seed 5:" in p.stdout  # the policy ran in the sim


def test_objects_list_and_make(tmp_path: Path) -> None:
    p = run("objects", "list", "--json")
    assert p.returncode == 0 and "grasp/passive" in json.loads(p.stdout)["mug"]
    p = run("objects", "make", "mug", "--seed", "3", "--out", str(tmp_path / "mug.obj"))
    assert p.returncode == 0, p.stderr
    side = json.loads((tmp_path / "mug.obj.parts.json").read_text())
    assert side["category"] == "mug" and len(side["face_labels"]) == json.loads(p.stdout)["faces"]
    assert run("objects", "make", "spaceship", "--out", str(tmp_path / "x.obj")).returncode == 2


def _moved_copy(src: Path, dst: Path, yaw: float, shift: list[float]) -> None:
    import numpy as np
    import trimesh

    m = trimesh.load(src, force="mesh", process=False)
    t = trimesh.transformations.rotation_matrix(yaw, [0, 0, 1])
    t[:3, 3] = shift
    m.apply_transform(t)
    m.export(dst)
    assert np.isfinite(m.vertices).all()


def test_align_json_contract_moves_with_the_object(tmp_path: Path) -> None:
    """The CLI reports the frame in the file's coordinates: turn and shift the file, the point follows."""
    import numpy as np
    import trimesh

    src = tmp_path / "kettle.obj"
    assert run("objects", "make", "kettle", "--seed", "2", "--out", str(src)).returncode == 0
    ref_p = run("align", str(src), "--action", "pour", "--role", "active", "--category", "kettle", "--json")
    assert ref_p.returncode == 0, ref_p.stderr
    ref = json.loads(ref_p.stdout)
    assert ref.keys() >= {"mesh_sha256", "action", "role", "category", "regions", "functional_point", "yaw",
                          "symmetric", "frame"}
    for yaw, shift in ((1.1, [0.4, -0.2, 0.0]), (-2.5, [-1.0, 3.0, 0.7])):
        dst = tmp_path / f"moved{yaw}.obj"
        _moved_copy(src, dst, yaw, shift)
        p = run("align", str(dst), "--action", "pour", "--role", "active", "--json")
        assert p.returncode == 0, p.stderr
        out = json.loads(p.stdout)
        t = trimesh.transformations.rotation_matrix(yaw, [0, 0, 1])
        t[:3, 3] = shift
        expect = trimesh.transform_points(np.array([ref["functional_point"]]), t)[0]
        assert np.linalg.norm(np.array(out["functional_point"]) - expect) < 0.005
        assert abs(np.angle(np.exp(1j * (out["yaw"] - ref["yaw"] - yaw)))) < np.radians(5)


def test_align_pair_and_preview(tmp_path: Path) -> None:
    a, b = tmp_path / "a.obj", tmp_path / "b.obj"
    run("objects", "make", "mug", "--seed", "3", "--out", str(a))
    run("objects", "make", "mug", "--seed", "4", "--out", str(b))
    png = tmp_path / "p.png"
    p = run("align", str(a), "--to", str(b), "--action", "grasp", "--role", "passive", "--preview", str(png),
            "--json")
    assert p.returncode == 0, p.stderr
    assert "alignment_yaw" in json.loads(p.stdout)
    assert png.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize("args", [
    ("--action", "grasp", "--role", "passive"),
    ("--action", "grasp", "--role", "active"),
    ("--action", "grasp", "--role", "passive", "--mode", "magic"),
])
def test_align_bad_input_exits_2(tmp_path: Path, args: tuple[str, ...]) -> None:
    bad = tmp_path / "bad.obj"
    bad.write_text("this is not a mesh\n")
    good = tmp_path / "cup.obj"
    run("objects", "make", "cup", "--out", str(good))
    target = bad if args[3] == "passive" and len(args) == 4 else good
    p = run("align", str(target), *args, "--json")
    assert p.returncode == 2 and p.stderr.startswith("error: ") and "Traceback" not in p.stderr


def test_bench_tables_add_refuses_tables_of_another_budget_before_running(tmp_path: Path) -> None:
    (tmp_path / "tables.json").write_text(json.dumps({"budget": {"base_demos": 6, "per_demo": 1, "train_steps": 600,
                                                                 "episodes": 3, "seeds": 1}}))
    p = run("bench", "tables", "--methods", "funcanon", "--levels", "category", "--add", "--out", str(tmp_path),
            "--work", str(tmp_path / "work"))
    assert p.returncode == 2 and "another budget" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "work").exists()  # refused before any data set or training began


def test_bench_tables_refuses_a_checkpoint_of_another_training_length(tmp_path: Path) -> None:
    # a quick run's checkpoint where a full run would look for its own: used as it is, it would fill the full
    # tables with a 600-step policy
    ckpt = tmp_path / "work" / "ckpt" / "funcanon"
    ckpt.mkdir(parents=True)
    (ckpt / "model.pt").write_bytes(b"x")
    (ckpt / "train.json").write_text(json.dumps({"steps": 600}))
    p = run("bench", "tables", "--methods", "funcanon", "--levels", "pose", "--out", str(tmp_path / "out"),
            "--work", str(tmp_path / "work"))
    assert p.returncode == 2 and "trained for 600 steps" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()
