"""The transfer benchmark (issue 5): open-loop replay success of transferred demonstrations per task x level x
frame variant (and the paper's translation form with functional frames), from expert demonstrations on the
base instances to the scenes of a split, with `funcanon datagen`'s re-aims (`--aim`; 0: one replay each); and the
wall time of `funcanon datagen` per 100 validated episodes.

Targets with functional frames: >= 80 % at instance level, >= 70 % at category level (training split); 100
validated episodes in <= 10 minutes on this 2-core CPU. The test split's categories, which no data set holds, say
how much of the policy's category-level miss the frames already have.

Run: .venv/bin/python -m bench.transfer [--base-demos 5] [--per-demo 2] [--split train|test] [--aim 2]
[--cells functional/frame,raw/frame] [--name transfer] [--no-speed] [--record]; writes NAME.{json,md}
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import mapped
from bench.stamp import ROOT, add_output_options, commit, output
from funcanon.datagen import (
    Settings,
    base_scene,
    source_demo,
    source_task,
    transfer_episode,
)
from funcanon.sim.splits import LEVELS
from funcanon.sim.tasks import TASKS, sample_scene

CELLS = [("functional", "frame"), ("functional", "translation"), ("geom-only", "frame"), ("raw", "frame")]


def _replay(args: tuple[Settings, Path, str, str, str, str, int, int]) -> dict[str, object]:
    settings, out, task, level, variant, form, base, copy = args
    seed = 1000 * base + copy + 1  # the same target scenes for every variant
    scene = sample_scene(task, level, settings.split, np.random.default_rng(seed))
    source = source_task(task, scene)
    demo = source_demo(settings, out, source, base)
    if demo is None:
        return {"task": task, "level": level, "variant": variant, "form": form, "skipped": True}
    r = transfer_episode(demo, base_scene(source), scene, seed, variant, form, aim=settings.aim,
                         centre_m=settings.centre_m)
    return {"task": task, "level": level, "variant": variant, "form": form, "success": r.success,
            "subtask_success": r.subtask_success, "residual": r.residual, "seconds": r.seconds,
            "instances": {k: [o.category, o.seed] for k, o in scene.objects.items()}}


def transfer_table(base_demos: int, per_demo: int, split: str, aim: int,
                   cells: list[tuple[str, str]]) -> dict[str, object]:
    settings = Settings(list(TASKS), base_demos, per_demo, split, "functional", False, 0, aim=aim)
    with tempfile.TemporaryDirectory() as tmp, get_context("spawn").Pool(2) as pool:
        out = Path(tmp)
        bases = [(settings, out, t, b) for t in TASKS for b in range(base_demos)]
        pool.starmap(source_demo, bases, chunksize=1)
        jobs = [(settings, out, t, lv, v, f, b, c) for t in TASKS for lv in LEVELS for v, f in cells
                for b in range(base_demos) for c in range(per_demo)]
        rows = mapped(pool, _replay, jobs, "transferred replays")
    table: dict[str, object] = {}
    for t in TASKS:
        for lv in LEVELS:
            for v, f in cells:
                rs = [r for r in rows if (r["task"], r["level"], r["variant"], r["form"]) == (t, lv, v, f)
                      and not r.get("skipped")]
                if not rs:
                    continue
                table[f"{t}/{lv}/{v}/{f}"] = {
                    "episodes": len(rs), "success_rate": round(sum(bool(r["success"]) for r in rs) / len(rs), 3),
                    "sub1_rate": round(sum(bool(r["subtask_success"][0]) for r in rs) / len(rs), 3),  # type: ignore[index]
                    "seconds_median": round(float(np.median([r["seconds"] for r in rs])), 2),
                    "failed": [r["instances"] for r in rs if not r["success"]]}
    return table


def datagen_speed(base_demos: int, per_demo: int) -> dict[str, object]:
    """Wall time of the real command, end to end (its processes, its imports), per 100 validated episodes."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        p = subprocess.run([str(ROOT / ".venv" / "bin" / "funcanon"), "datagen", "--out", tmp, "--base-demos",
                            str(base_demos), "--per-demo", str(per_demo), "--json"],
                           capture_output=True, text=True, check=True)
        seconds = time.perf_counter() - t0
    out = json.loads(p.stdout)
    return {"command": f"funcanon datagen --base-demos {base_demos} --per-demo {per_demo}", "jobs": out["jobs"],
            "validated": out["episodes"], "seconds": round(seconds, 1),
            "seconds_per_100_validated": round(100 * seconds / max(1, out["episodes"]), 1),
            "levels": out["levels"]}


def markdown(result: dict[str, Any]) -> str:
    cells = [tuple(c.split("/")) for c in result["cells"]]
    replays = f"up to {1 + result['aim']} replays each (a missed pour aimed again, a grasp that closed high " \
              "lowered)" if result["aim"] else "one replay each"
    lines = [f"# Transfer benchmark ({result['date']}, commit {result['code']})", "",
             f"`{result['command']}`", "",
             f"Open-loop replay success of transferred expert demonstrations (base instances -> {result['split']}"
             f"-split scenes, {replays}), per task, level and frame variant; in brackets the transfers tried and "
             "how many of them held their grasp. Targets with functional frames: >= 80 % at instance level, "
             ">= 70 % at category level.", "",
             "| task | level | " + " | ".join(f"{v} ({f})" for v, f in cells) + " |",
             "|---|---|" + "---|" * len(cells)]
    table = result["transfer"]
    assert isinstance(table, dict)
    for t in TASKS:
        for lv in LEVELS:
            row = [table.get(f"{t}/{lv}/{v}/{f}") for v, f in cells]
            lines.append(f"| {t} | {lv} | " + " | ".join(
                f"{c['success_rate']:.0%} ({c['episodes']}, grasp {c['sub1_rate']:.0%})" if c else "-"
                for c in row) + " |")
    speed = result.get("datagen")
    if isinstance(speed, dict):
        lines += ["", f"`{speed['command']}`: {speed['validated']} validated episodes of {speed['jobs']} in "
                  f"{speed['seconds']} s, {speed['seconds_per_100_validated']} s per 100 validated (target <= 600 s)."]
    return "\n".join([*lines, ""])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--base-demos", type=int, default=5)
    ap.add_argument("--per-demo", type=int, default=2)
    ap.add_argument("--speed-base-demos", type=int, default=6)
    ap.add_argument("--speed-per-demo", type=int, default=3)
    ap.add_argument("--no-speed", action="store_true", help="skip timing funcanon datagen")
    ap.add_argument("--split", choices=("train", "test"), default="train", help="the target scenes' split")
    ap.add_argument("--aim", type=int, default=Settings.aim, help="re-aims per replay, as funcanon datagen --aim")
    ap.add_argument("--cells", default=",".join(f"{v}/{f}" for v, f in CELLS),
                    help="comma-separated variant/form pairs")
    ap.add_argument("--name", default="transfer", help="the results' file name (NAME.json, NAME.md)")
    add_output_options(ap, "transfer")
    args = ap.parse_args()
    named = {f"{v}/{f}": (v, f) for v, f in CELLS}
    unknown = [c for c in args.cells.split(",") if c.strip() not in named]
    if unknown:
        ap.error(f"--cells: unknown {', '.join(unknown)}; choose from {', '.join(named)}")
    cells = [named[c.strip()] for c in args.cells.split(",")]
    t0 = time.perf_counter()
    result: dict[str, Any] = {
        "bench": "transfer", "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "code": commit(),
        "command": " ".join(["python -m bench.transfer", *sys.argv[1:]]), "split": args.split, "aim": args.aim,
        "cells": [f"{v}/{f}" for v, f in cells],
        "targets": {"functional_instance": 0.8, "functional_category": 0.7, "seconds_per_100_validated": 600},
        "transfer": transfer_table(args.base_demos, args.per_demo, args.split, args.aim, cells)}
    if not args.no_speed:
        result["datagen"] = datagen_speed(args.speed_base_demos, args.speed_per_demo)
    result["seconds"] = round(time.perf_counter() - t0, 1)
    out = output(args, "transfer")
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{args.name}.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / f"{args.name}.md").write_text(markdown(result))
    print(markdown(result))


if __name__ == "__main__":
    main()
