"""The default policy closed loop in the sim, as `funcanon eval` runs it: every task at pose, instance and category
level, and the robustness rows at pose level (tracker noise of 5 mm / 3 deg; the depth tracker), on the test split,
episode seeds 0 to N-1 (`funcanon eval --episodes N --seeds 1`), two episodes at a time.

Run: .venv/bin/python bench/policy_eval.py [--ckpt PATH] [--episodes 16] [--workers 2]
     writes bench/results/policy_eval.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from multiprocessing import get_context
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.common import mapped  # noqa: E402
from funcanon.bench.tables import LEVELS, cell, episode  # noqa: E402
from funcanon.policy.config import DEFAULT_CKPT  # noqa: E402
from funcanon.sim.tasks import TASKS  # noqa: E402

ROBUSTNESS = {"noise_5mm_3deg": ("ground_truth", 0.005, 3.0), "depth": ("depth", 0.0, 0.0)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ckpt", type=Path, default=DEFAULT_CKPT)
    ap.add_argument("--episodes", type=int, default=16)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    n = args.episodes
    clean = [(args.ckpt, "funcanon", t, lv, k, "ground_truth", 0.0, 0.0) for t in TASKS for lv in LEVELS
             for k in range(n)]
    robust = [(args.ckpt, "funcanon", t, "pose", k, *spec) for name, spec in ROBUSTNESS.items() for t in TASKS
              for k in range(n)]
    t0 = time.perf_counter()
    with get_context("spawn").Pool(args.workers) as pool:
        rows = mapped(pool, episode, clean + robust, "closed-loop episodes")
    rows_clean, rows_robust = rows[:len(clean)], rows[len(clean):]

    def summary(rs: list[dict[str, object]], task: str, level: str) -> dict[str, object]:
        return {"task": task, "level": level, **cell(rs, 1), "failures": sorted({str(r["failure"]) for r in rs
                                                                                if r["failure"]})}

    cells = [summary([r for r in rows_clean if (r["task"], r["level"]) == (t, lv)], t, lv) for t in TASKS
             for lv in LEVELS]
    robustness = {f"{t}_{name}": summary([r for r in rows_robust if r["task"] == t and
                                          (r["tracker"], r["noise_m"]) == (spec[0], spec[1])], t, "pose")
                  for name, spec in ROBUSTNESS.items() for t in TASKS}
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout
    result = {"bench": "policy_eval", "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
              "checkpoint": str(args.ckpt.relative_to(ROOT) if args.ckpt.is_relative_to(ROOT) else args.ckpt),
              "code": commit.strip(), "seconds": round(time.perf_counter() - t0, 1),
              "command": f"bench/policy_eval.py --episodes {n} (= funcanon eval --task T --level L --episodes {n} "
                         f"--seeds 1 [--noise-mm 5 --noise-deg 3 | --tracker depth]: episode seeds 0-{n - 1}, test "
                         "split)",
              "cells": cells, "robustness": robustness}
    out = ROOT / "bench" / "results"
    out.mkdir(parents=True, exist_ok=True)
    (out / "policy_eval.json").write_text(json.dumps(result, indent=1) + "\n")
    for c in cells + list(robustness.values()):
        print(f"{c['task']:7s} {c['level']:9s} {c['success_rate_mean']:.0%}  sub {c['subtask_success_rate']}")
    print(f"{time.perf_counter() - t0:.0f} s; bench/results/policy_eval.json")


if __name__ == "__main__":
    main()
