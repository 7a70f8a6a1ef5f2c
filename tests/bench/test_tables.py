"""The paper's tables (bench.tables): their plan, cells, Markdown and chart, and the data sets they share."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest


def test_tables_render_as_markdown_and_a_chart(tmp_path: Path) -> None:
    from bench.tables import LEVELS, METHODS, Budget, markdown, write
    from funcanon.sim.tasks import TASKS

    cell = {"episodes": 3, "success_rate_mean": 0.5, "success_rate_std": 0.1, "subtask_success_rate": [1.0, 0.5]}
    result = {"quick": True, "date": "today", "budget": Budget.of(True).__dict__,
              "table1": {f"{m}/{t}/{lv}": cell for m in METHODS for t in TASKS for lv in LEVELS},
              "table2": {m: cell for m in METHODS},
              "robustness": {f"{t}/{k}": cell for t in TASKS for k in ("clean", "noise_5mm_3deg", "depth")}}
    md = markdown(result)
    assert "| funcanon | 50% ± 10% |" in md and "| monolithic | 100% | 50% | 50% |" in md and "not run" not in md
    write(result, tmp_path, "funcanon bench tables --quick", "abc123")
    assert (tmp_path / "tables.png").stat().st_size > 1000 and "abc123" in (tmp_path / "tables.md").read_text()


def test_tables_of_some_methods_and_levels_say_what_was_not_run(tmp_path: Path) -> None:
    from bench.tables import TABLE2, Budget, markdown, write

    cell = {"episodes": 2, "success_rate_mean": 0.25, "success_rate_std": 0.0, "subtask_success_rate": [1.0, 0.25]}
    result = {"quick": False, "date": "today", "budget": Budget.of(False).__dict__,
              "table1": {f"{m}/{t}/category": cell for m in ("funcanon", "no-func-frame")
                         for t in ("put_in", "pour", "water")},
              "table2": {m: cell for m in ("funcanon", "no-func-frame")}, "robustness": {}}
    assert TABLE2 == "pour/category"  # the paper's Table II is Pick, Pour (L2)
    md = markdown(result)
    assert "| no-func-frame | not run | not run | 25% ± 0% |" in md and "geom-only" not in md
    assert "| no-func-frame | 100% | 25% | 25% |" in md and "## Robustness (FunCanon, pose level)\n\nnot run" in md
    write(result, tmp_path, "funcanon bench tables --levels category", "abc123")
    assert (tmp_path / "tables.png").stat().st_size > 1000


def test_a_table_cell_is_the_mean_and_spread_over_seeds_with_the_reasons_for_failing() -> None:
    from bench.tables import cell

    rows = [{"seed": sd, "success": ok, "subtask_success": [True, ok], "failure": why}
            for sd, ok, why in [(0, True, None), (1, False, "step 2: too little water"), (1000, True, None),
                                (1001, True, None)]]
    c = cell(rows, seeds=2)
    assert (c["episodes"], c["success_rate_mean"], c["success_rate_std"]) == (4, 0.75, 0.25)
    assert c["subtask_success_rate"] == [1.0, 0.75] and c["failures"] == ["step 2: too little water"]


def test_a_tables_plan_refuses_what_it_cannot_run(tmp_path: Path) -> None:
    from bench.tables import Budget, Plan

    ckpt = tmp_path / "model.pt"
    ckpt.write_bytes(b"x")
    plan = Plan(Budget.of(False), ("funcanon",), ("category",), False, {"funcanon": ckpt}).with_episodes(16, 1)
    assert (plan.budget.episodes, plan.budget.seeds, plan.budget.train_steps) == (16, 1, 3000)
    for methods, levels, given, needle in [
            (("magic",), ("pose",), {}, "unknown method"), (("funcanon",), (), {}, "unknown level"),
            (("funcanon",), ("pose",), {"monolithic": ckpt}, "does not measure"),
            (("funcanon",), ("pose",), {"funcanon": tmp_path / "no.pt"}, "no checkpoint")]:
        with pytest.raises(ValueError, match=needle):
            Plan(Budget.of(False), methods, levels, True, given)


def test_a_failed_training_of_the_tables_says_so_and_nothing_hangs(tmp_path: Path) -> None:
    from bench.tables import train_all

    with pytest.raises(Exception, match="is not a data set"):  # whichever of the two is found failed first
        train_all({"c": (tmp_path / "no-such-data", tmp_path / "c"), "d": (tmp_path / "none", tmp_path / "d")}, 2, 0)


def test_the_tables_set_up_derives_monolithic_from_funcanons_replays(tmp_path: Path) -> None:
    from bench.tables import Budget, checkpoints

    said: list[str] = []
    seen: list[tuple[str, int, int]] = []
    ckpts = checkpoints(["funcanon", "monolithic"], tmp_path, Budget(1, 0, 2, 1, 1), log=said.append,
                        progress=lambda what, done, total: seen.append((what, done, total)))
    assert all(p.is_file() for p in ckpts.values())
    trainings = [(done, total) for what, done, total in seen if what == "trainings"]  # side by side, one bar
    assert trainings[-1] == (4, 4) and [d for d, _ in trainings] == sorted(d for d, _ in trainings)
    assert [line for line in said if "data set" in line] == [
        "funcanon: data set (functional frames) ...", "monolithic: data set (funcanon's replays, as one step) ..."]
    data = tmp_path / "data"
    index = json.loads((data / "monolithic" / "index.json").read_text())
    assert index["settings"]["monolithic"] and index["jobs"].keys() == \
        json.loads((data / "funcanon" / "index.json").read_text())["jobs"].keys()
    for e in index["jobs"].values():
        if e["file"]:
            with np.load(data / "monolithic" / e["file"]) as z:
                assert json.loads(str(z["step0/meta"]))["actor"] == "robot gripper" and "step1/meta" not in z.files
    # nothing was recorded for it: its demonstrations are FunCanon's files
    for f in (data / "monolithic" / "base").iterdir():
        assert f.stat().st_ino == (data / "funcanon" / "base" / f.name).stat().st_ino
    assert checkpoints(["funcanon", "monolithic"], tmp_path, Budget(1, 0, 2, 1, 1), log=said.append) == ckpts
    assert len(said) == 3  # the second time: nothing to make


def test_the_methods_data_sets_share_the_experts_base_demonstrations(tmp_path: Path) -> None:
    from funcanon.datagen import share_files

    src, dst = tmp_path / "a" / "base", tmp_path / "b" / "base"
    share_files(src, dst)  # nothing recorded yet: nothing to share
    assert not dst.exists()
    src.mkdir(parents=True)
    (src / "pour-0000.npz").write_bytes(b"demo")
    (src / "pour-0001.failed").touch()
    (src / ".pour-0002.123.tmp.npz").write_bytes(b"half")  # a recording under way
    dst.mkdir(parents=True)
    (dst / "water-0000.npz").write_bytes(b"its own")
    share_files(src, dst)
    assert sorted(f.name for f in dst.iterdir()) == ["pour-0000.npz", "pour-0001.failed", "water-0000.npz"]
    assert (dst / "pour-0000.npz").read_bytes() == b"demo" and (dst / "water-0000.npz").read_bytes() == b"its own"
    share_files(dst, src)
    assert (src / "water-0000.npz").read_bytes() == b"its own"


def test_a_run_adds_its_methods_to_the_tables_of_an_earlier_run_of_the_same_budget(tmp_path: Path) -> None:
    from bench.tables import Budget, existing, markdown, merge, write

    def run(method: str, rate: float, budget: Budget) -> dict[str, Any]:
        cell = {"episodes": 10, "success_rate_mean": rate, "success_rate_std": 0.0,
                "subtask_success_rate": [1.0, rate]}
        return {"quick": False, "date": "today", "budget": budget.__dict__, "seconds": 100.0, "setup_seconds": 50.0,
                "checkpoints": {method: f"{method}.pt"}, "table1": {f"{method}/pour/category": cell},
                "table2": {method: cell}, "robustness": {}}

    full = Budget.of(False)
    assert "Made in 150 s: 50 s of data sets and training, 100 s of episodes." in markdown(run("funcanon", 0.5, full))
    write(run("funcanon", 0.5, full), tmp_path, "funcanon bench tables --methods funcanon", "aaa111")
    stamp = {"gemm_gmacs_per_s": [9.5, 12.0], "probe_shapes": [[16, 320, 64]], "torch_threads": 2, "cpus": 2}
    write({**run("monolithic", 0.2, full), "machine": stamp}, tmp_path,
          "funcanon bench tables --methods monolithic", "bbb222", existing(tmp_path))
    both = existing(tmp_path)
    assert both is not None and set(both["table2"]) == {"funcanon", "monolithic"} and both["seconds"] == 200.0
    assert [r["commit"] for r in both["runs"]] == ["aaa111", "bbb222"] and both["commit"] == "bbb222"
    assert "setup_seconds" not in both and [r["setup_seconds"] for r in both["runs"]] == [50.0, 50.0]
    assert "| monolithic | 100% | 20% | 20% |" in markdown(both) and "| funcanon | 100% | 50% | 50% |" in markdown(both)
    md = (tmp_path / "tables.md").read_text()  # each row's run is named
    assert "- `funcanon bench tables --methods funcanon` at commit aaa111 (today, 100 s of episodes)" in md
    assert "- `funcanon bench tables --methods monolithic` at commit bbb222" in md
    assert both["runs"][1]["machine"] == stamp and "machine" not in both["runs"][0]  # each run's spell, where known
    assert "ran at 9.5 G MAC/s at the start and 12 at the end" in md
    write(run("monolithic", 0.3, full), tmp_path, "again", "ccc333", both)  # a method run again replaces its cells
    assert existing(tmp_path)["table2"]["monolithic"]["success_rate_mean"] == 0.3  # type: ignore[index]
    with pytest.raises(ValueError, match="another budget"):
        merge(both, run("geom-only", 0.4, Budget.of(True)))
