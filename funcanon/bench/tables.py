"""The paper's tables in sim (issue 6): Table I (success per task and level, FunCanon against the baselines),
Table II (Sub1-SR, Sub2-SR and SR of water at category level for FunCanon and its ablations), and robustness
(tracker noise of 5 mm / 3 deg, the depth tracker). Each method is a policy trained on its own data set:

| method          | data set                         |
| funcanon        | functional frames, AVO steps     |
| geom-only       | geom-only frames                 |
| no-func-frame   | raw frames (SPOT-style)          |
| monolithic      | functional frames, one step      |

Data sets and checkpoints are built when missing (`funcanon datagen`, `funcanon train`) under `work`.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from funcanon.datagen import Settings, generate
from funcanon.sim.tasks import TASKS, subtask_rates

LEVELS = ("pose", "instance", "category")
METHODS = {"funcanon": ("functional", False), "geom-only": ("geom-only", False),
           "no-func-frame": ("raw", False), "monolithic": ("functional", True)}


@dataclass(frozen=True)
class Budget:
    base_demos: int
    per_demo: int
    train_steps: int
    episodes: int
    seeds: int

    @classmethod
    def of(cls, quick: bool) -> Budget:
        return cls(6, 1, 600, 3, 1) if quick else cls(48, 1, 3000, 25, 3)  # full: the default checkpoint's recipe


def checkpoint(method: str, work: Path, budget: Budget, seed: int = 0,
               log: Callable[[str], None] = print) -> Path:
    """The method's policy, trained on its data set; both are made where missing."""
    from funcanon.policy.train import train

    variant, monolithic = METHODS[method]
    data = work / "data" / method
    ckpt = work / "ckpt" / method / "model.pt"
    if not ckpt.exists():
        log(f"{method}: data set ({variant} frames{', monolithic' if monolithic else ''}) ...")
        generate(Settings(list(TASKS), budget.base_demos, budget.per_demo, "train", variant, monolithic, seed), data)
        log(f"{method}: training {budget.train_steps} steps ...")
        train(data, ckpt.parent, budget.train_steps, seed)
    return ckpt


def episode(args: tuple[Path, str, str, str, int, str, float, float]) -> dict[str, Any]:
    """One closed-loop episode of (checkpoint, method, task, level, seed, tracker, noise m, noise deg), as a row."""
    from funcanon.policy.executor import run_policy_episode
    from funcanon.policy.train import load_policy

    ckpt, method, task, level, seed, tracker, noise_m, noise_deg = args
    variant, monolithic = METHODS[method]
    r = run_policy_episode(load_policy(ckpt), task, level, seed, "test", tracker, noise_m, noise_deg, variant,
                           monolithic=monolithic)
    return {"method": method, "task": task, "level": level, "seed": seed, "tracker": tracker, "noise_m": noise_m,
            "success": r.success, "subtask_success": r.subtask_success, "failure": r.failure}


def cell(rows: list[dict[str, Any]], seeds: int) -> dict[str, Any]:
    """A table cell from its episodes' rows: success rate mean and std over the seeds (episode seed // 1000)."""
    rates = [np.mean([r["success"] for r in rows if r["seed"] // 1000 == s]) for s in range(seeds)]
    return {"episodes": len(rows), "success_rate_mean": round(float(np.mean(rates)), 3),
            "success_rate_std": round(float(np.std(rates)), 3),
            "subtask_success_rate": subtask_rates([r["subtask_success"] for r in rows])}


def build(work: Path, quick: bool, workers: int = 2, log: Callable[[str], None] = print) -> dict[str, Any]:
    budget = Budget.of(quick)
    ckpts = {m: checkpoint(m, work, budget, log=log) for m in METHODS}
    seeds = [1000 * s + k for s in range(budget.seeds) for k in range(budget.episodes)]
    jobs = [(ckpts[m], m, t, lv, sd, "ground_truth", 0.0, 0.0) for m in METHODS for t in TASKS for lv in LEVELS
            for sd in seeds]
    jobs += [(ckpts["funcanon"], "funcanon", t, "pose", sd, tr, nm, nd) for t in TASKS for sd in seeds
             for tr, nm, nd in (("ground_truth", 0.005, 3.0), ("depth", 0.0, 0.0))]
    log(f"{len(jobs)} episodes ...")
    t0 = time.perf_counter()
    with get_context("spawn").Pool(workers) as pool:
        rows = pool.map(episode, jobs, chunksize=1)
    clean = [r for r in rows if r["tracker"] == "ground_truth" and r["noise_m"] == 0.0]
    table1 = {f"{m}/{t}/{lv}": cell([r for r in clean if (r["method"], r["task"], r["level"]) == (m, t, lv)],
                                    budget.seeds)
              for m in METHODS for t in TASKS for lv in LEVELS}
    table2 = {m: table1[f"{m}/water/category"] for m in METHODS}
    robust = {}
    for t in TASKS:
        robust[f"{t}/clean"] = table1[f"funcanon/{t}/pose"]
        robust[f"{t}/noise_5mm_3deg"] = cell([r for r in rows if r["task"] == t and r["noise_m"] > 0], budget.seeds)
        robust[f"{t}/depth"] = cell([r for r in rows if r["task"] == t and r["tracker"] == "depth"], budget.seeds)
    return {"bench": "tables", "quick": quick, "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "budget": budget.__dict__, "seconds": round(time.perf_counter() - t0, 1), "table1": table1,
            "table2": table2, "robustness": robust,
            "failures": sorted({r["failure"] for r in rows if r["failure"]})}


def markdown(result: dict[str, Any]) -> str:
    t1, lines = result["table1"], [f"# The paper's tables in sim ({result['date']}, quick={result['quick']})", ""]
    lines += ["## Table I: success rate (mean ± std over seeds)", "",
              "| method | " + " | ".join(f"{t} {lv}" for t in TASKS for lv in LEVELS) + " |",
              "|---|" + "---|" * (len(TASKS) * len(LEVELS))]
    for m in METHODS:
        lines.append(f"| {m} | " + " | ".join(
            f"{t1[f'{m}/{t}/{lv}']['success_rate_mean']:.0%} ± {t1[f'{m}/{t}/{lv}']['success_rate_std']:.0%}"
            for t in TASKS for lv in LEVELS) + " |")
    lines += ["", "## Table II: water at category level", "", "| method | Sub1-SR | Sub2-SR | SR |",
              "|---|---|---|---|"]
    for m, c in result["table2"].items():
        lines.append(f"| {m} | {c['subtask_success_rate'][0]:.0%} | {c['subtask_success_rate'][1]:.0%} | "
                     f"{c['success_rate_mean']:.0%} |")
    lines += ["", "## Robustness (FunCanon, pose level)", "", "| task | clean | 5 mm / 3° noise | depth tracker |",
              "|---|---|---|---|"]
    rb = result["robustness"]
    for t in TASKS:
        lines.append(f"| {t} | " + " | ".join(f"{rb[f'{t}/{k}']['success_rate_mean']:.0%}"
                                               for k in ("clean", "noise_5mm_3deg", "depth")) + " |")
    return "\n".join(lines) + "\n"


def chart(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 3.8), dpi=100)
    cells = [f"{t}\n{lv}" for t in TASKS for lv in LEVELS]
    width = 0.8 / len(METHODS)
    for k, m in enumerate(METHODS):
        vals = [result["table1"][f"{m}/{t}/{lv}"]["success_rate_mean"] for t in TASKS for lv in LEVELS]
        ax.bar(np.arange(len(cells)) + k * width, vals, width, label=m)
    ax.set_xticks(np.arange(len(cells)) + 0.4 - width / 2, cells, fontsize=8)
    ax.set_ylabel("success rate")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write(result: dict[str, Any], out: Path, command: str, commit: str) -> None:
    out.mkdir(parents=True, exist_ok=True)
    result = {**result, "command": command, "commit": commit}
    (out / "tables.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "tables.md").write_text(markdown(result) + f"\n`{command}` at commit {commit}\n")
    chart(result, out / "tables.png")
