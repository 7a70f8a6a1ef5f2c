"""The default policy closed loop in the sim, as `funcanon eval` runs it: every task at pose, instance and category
level, and the robustness rows at pose level (tracker noise of 5 mm / 3 deg; the depth tracker), on the test split,
episode seeds 0 to N-1 (`funcanon eval --episodes N --seeds 1`), two episodes at a time. The episodes are
`funcanon bench tables`' (FunCanon's rows only, the checkpoint given); this writes them per cell with the reasons
the episodes failed.

Run: .venv/bin/python -m bench.policy_eval [--ckpt PATH] [--episodes 16] [--workers 2] [--out FILE]
     [--name NAME] [--record]; writes NAME.json
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from bench.common import repo_path
from bench.stamp import ROOT, add_output_options, commit, machine, machine_speed, output
from bench.tables import LEVELS, Budget, Plan, build
from funcanon.datagen import file_sha256
from funcanon.policy.config import DEFAULT_CKPT
from funcanon.progress import LoggedProgress
from funcanon.sim.tasks import TASKS

ROBUSTNESS = ("noise_5mm_3deg", "depth")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ckpt", type=Path, default=DEFAULT_CKPT)
    ap.add_argument("--episodes", type=int, default=16)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--name", default="policy_eval", help="the results' file name (NAME.json)")
    add_output_options(ap, "policy_eval")
    args = ap.parse_args()
    n = args.episodes
    speed = machine_speed()
    plan = Plan(Budget.of(False), methods=("funcanon",), checkpoints={"funcanon": args.ckpt}).with_episodes(n, 1)
    with LoggedProgress() as bar, tempfile.TemporaryDirectory() as work:
        job = bar.add_task("closed-loop episodes", total=None)
        result = build(Path(work), plan, args.workers, log=lambda _: None,
                       progress=lambda _what, done, total: bar.update(job, completed=done, total=total))
    cells = [{"task": t, "level": lv, **result["table1"][f"funcanon/{t}/{lv}"]} for t in TASKS for lv in LEVELS]
    robustness = {f"{t}_{name}": {"task": t, "level": "pose", **result["robustness"][f"{t}/{name}"]}
                  for name in ROBUSTNESS for t in TASKS}
    out = {"bench": "policy_eval", "date": result["date"],
           "checkpoint": repo_path(args.ckpt), "sha256": file_sha256(args.ckpt),
           "code": commit(ROOT), "seconds": result["seconds"],
           "command": f"python -m bench.policy_eval --episodes {n} (= funcanon eval --task T --level L --episodes {n} "
                      f"--seeds 1 [--noise-mm 5 --noise-deg 3 | --tracker depth]: episode seeds 0-{n - 1}, test split)",
           "cells": cells, "robustness": robustness, "machine": machine(speed)}
    path = (output(args, "policy_eval") / f"{args.name}.json").resolve()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1) + "\n")
    for c in cells + list(robustness.values()):
        print(f"{c['task']:7s} {c['level']:9s} {c['success_rate_mean']:.0%}  sub {c['subtask_success_rate']}")
    print(f"{result['seconds']:.0f} s; {repo_path(path)}")


if __name__ == "__main__":
    main()
