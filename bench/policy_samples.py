"""Acting on one sampled chunk against the consensus of several (issue 6): the policy closed loop in the sim with
`run_policy_episode(..., samples=K)` for each K asked, every task at pose, instance and category level, episode
seeds 0 to N-1 on the test split (as `funcanon eval --samples K --episodes N --seeds 1`), two episodes at a time;
per cell the success rate, the grasps that held (Sub1-SR) and the reasons the episodes failed.

Run: .venv/bin/python bench/policy_samples.py [--ckpt PATH] [--samples 1,8] [--episodes 30]
     writes bench/results/policy_samples.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from multiprocessing import get_context
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from bench.common import mapped, repo_path  # noqa: E402
from funcanon.bench import commit  # noqa: E402
from funcanon.bench.tables import LEVELS  # noqa: E402
from funcanon.datagen import file_sha256  # noqa: E402
from funcanon.policy.config import DEFAULT_CKPT  # noqa: E402
from funcanon.sim.tasks import TASKS, subtask_rates  # noqa: E402


def episode(args: tuple[Path, int, str, str, int]) -> dict[str, Any]:
    """One closed-loop episode of (checkpoint, samples, task, level, seed), as a row."""
    import torch

    from funcanon.policy.executor import run_policy_episode
    from funcanon.policy.train import frozen_policy

    torch.set_num_threads(1)  # two episodes at a time on two cores
    ckpt, samples, task, level, seed = args
    r = run_policy_episode(frozen_policy(ckpt), task, level, seed, "test", samples=samples)
    return {"samples": samples, "task": task, "level": level, "seed": seed, "success": r.success,
            "subtask_success": r.subtask_success, "failure": r.failure, "seconds": r.seconds}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ckpt", type=Path, default=DEFAULT_CKPT)
    ap.add_argument("--samples", default="1,8", help="comma-separated numbers of chunks per observation")
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "policy_samples.json")
    args = ap.parse_args()
    ks = [int(k) for k in args.samples.split(",")]
    jobs = [(args.ckpt, k, t, lv, s) for k in ks for t in TASKS for lv in LEVELS for s in range(args.episodes)]
    t0 = time.perf_counter()
    with get_context("spawn").Pool(args.workers) as pool:
        rows = mapped(pool, episode, jobs, "closed-loop episodes")
    cells = []
    for k in ks:
        for t in TASKS:
            for lv in LEVELS:
                mine = [r for r in rows if (r["samples"], r["task"], r["level"]) == (k, t, lv)]
                cells.append({"samples": k, "task": t, "level": lv, "episodes": len(mine),
                              "success_rate": round(float(np.mean([r["success"] for r in mine])), 3),
                              "subtask_success_rate": subtask_rates([r["subtask_success"] for r in mine]),
                              "seconds_per_episode_median": round(float(np.median([r["seconds"] for r in mine])), 2),
                              "failures": sorted({r["failure"] for r in mine if r["failure"]})})
    out = {"bench": "policy_samples", "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
           "checkpoint": repo_path(args.ckpt), "sha256": file_sha256(args.ckpt), "code": commit(ROOT),
           "seconds": round(time.perf_counter() - t0, 1),
           "command": f"bench/policy_samples.py --samples {args.samples} --episodes {args.episodes} (episode seeds "
                      f"0-{args.episodes - 1}, test split, ground-truth tracker)",
           "cells": cells}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    for c in cells:
        print(f"K={c['samples']:<2d} {c['task']:7s} {c['level']:9s} {c['success_rate']:.0%}  "
              f"sub {c['subtask_success_rate']}")
    print(f"{out['seconds']:.0f} s; {repo_path(args.out)}")


if __name__ == "__main__":
    main()
