"""The paper's tables in sim (issue 6): Table I (success per task and level, FunCanon against the baselines),
Table II (Sub1-SR, Sub2-SR and SR of pour at category level for FunCanon and its ablations: the paper's Pick, Pour
(L2)), and robustness (tracker noise of 5 mm / 3 deg, the depth tracker). Each method is a policy trained on its
own data set:

| method          | data set                         |
| funcanon        | functional frames, AVO steps     |
| geom-only       | geom-only frames                 |
| no-func-frame   | raw frames (SPOT-style)          |
| monolithic      | functional frames, one step      |

Data sets and checkpoints are built when missing (`funcanon datagen`, `funcanon train`) under `work`, unless a
checkpoint is given for the method; Monolithic's data set is FunCanon's replays stored as one step
(`datagen.derive`), and the trainings run side by side. A run may measure some methods and levels only; the cells
it leaves out are absent from its result and say "not run" in its Markdown.
"""

from __future__ import annotations

import contextlib
import json
import queue
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from bench.stamp import describe
from funcanon.datagen import Settings, derive, generate, share_files
from funcanon.sim.splits import LEVELS
from funcanon.sim.tasks import TASKS, subtask_rates

TABLE2 = "pour/category"  # the paper's Table II: Pick, Pour (L2) under category-level substitutions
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


@dataclass(frozen=True)
class Plan:
    """What one run measures: the budget, the methods and levels, whether the robustness rows, and checkpoints
    given per method (used as they are instead of being built)."""

    budget: Budget
    methods: tuple[str, ...] = tuple(METHODS)
    levels: tuple[str, ...] = LEVELS
    robustness: bool = True
    checkpoints: dict[str, Path] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, known, given in (("method", METHODS, self.methods), ("level", LEVELS, self.levels)):
            unknown = [g for g in given if g not in known]
            if unknown or not given:
                raise ValueError(f"unknown {name} '{','.join(unknown)}': choose from {', '.join(known)}")
        extra = [m for m in self.checkpoints if m not in self.methods]
        if extra:
            raise ValueError(f"a checkpoint is given for {', '.join(extra)}, which this run does not measure")
        missing = [f"{m}: {p}" for m, p in self.checkpoints.items() if not Path(p).is_file()]
        if missing:
            raise ValueError(f"no checkpoint at {', '.join(missing)}")

    def with_episodes(self, episodes: int | None, seeds: int | None) -> Plan:
        """The plan with the budget's episodes per seed and seeds replaced where given."""
        b = self.budget
        return replace(self, budget=replace(b, episodes=episodes or b.episodes, seeds=seeds or b.seeds))


Progress = Callable[[str, int, int], None]  # (what is under way, done, total)


def _quiet(what: str, done: int, total: int) -> None:
    """No progress shown."""


def check_work(work: Path, plan: Plan) -> None:
    """ValueError where `work` holds a checkpoint the plan would use that was trained for another number of steps
    (a quick run's, found by a full one): `checkpoint` uses what it finds."""
    for method in plan.methods:
        record = work / "ckpt" / method / "train.json"
        if method in plan.checkpoints or not (record.parent / "model.pt").exists() or not record.exists():
            continue
        steps = json.loads(record.read_text()).get("steps")
        if steps != plan.budget.train_steps:
            raise ValueError(f"{record.parent / 'model.pt'} was trained for {steps} steps and this budget trains "
                             f"{plan.budget.train_steps}: use another --work")


def data_set(method: str, work: Path, budget: Budget, seed: int = 0, workers: int = 2,
             log: Callable[[str], None] = print, progress: Progress = _quiet, made: dict[str, Path] | None = None
             ) -> Path:
    """The method's data set in `work/data/<method>`, made (or finished) where it is not and not in `made` (those
    this run has made): generated, `workers` episodes at a time, the experts' base demonstrations recorded once for
    every method; Monolithic's
    derived from FunCanon's replays, which are the same episodes stored as one step (`datagen.derive`; generated
    where those replays were not kept)."""
    made = {} if made is None else made
    if method in made:
        return made[method]
    variant, monolithic = METHODS[method]
    data = made[method] = work / "data" / method
    if monolithic:
        per_step = next(m for m, (v, mono) in METHODS.items() if v == variant and not mono)
        source = data_set(per_step, work, budget, seed, workers, log, progress, made)
        log(f"{method}: data set ({per_step}'s replays, as one step) ...")
        try:
            derive(source, data, monolithic=True)
            return data
        except ValueError as e:
            log(f"{method}: {e}")
    log(f"{method}: data set ({variant} frames{', monolithic' if monolithic else ''}) ...")
    shared = work / "data" / f"base-seed{seed}"
    share_files(shared, data / "base")
    generate(Settings(list(TASKS), budget.base_demos, budget.per_demo, "train", variant, monolithic, seed), data,
             workers, lambda done, total: progress(f"{method}: data set", done, total))
    share_files(data / "base", shared)
    return data


def checkpoints(methods: list[str], work: Path, budget: Budget, workers: int = 2, seed: int = 0,
                log: Callable[[str], None] = print, progress: Progress = _quiet) -> dict[str, Path]:
    """Each method's policy in `work/ckpt/<method>/model.pt`, trained on its data set where it is missing (and
    resumed where begun): the data sets one after another (each runs `workers` episodes at a time), then the
    trainings `workers` at a time, one torch thread each."""
    ckpts = {m: work / "ckpt" / m / "model.pt" for m in methods}
    made: dict[str, Path] = {}
    todo = {m: data_set(m, work, budget, seed, workers, log, progress, made) for m in methods
            if not ckpts[m].exists()}
    if todo:
        log(f"training {', '.join(todo)}: {budget.train_steps} steps each ...")
        train_all({m: (data, ckpts[m].parent) for m, data in todo.items()}, budget.train_steps, seed, workers,
                  progress)
    return ckpts


def train_all(runs: dict[str, tuple[Path, Path]], steps: int, seed: int, workers: int = 2,
              progress: Progress = _quiet) -> None:
    """Train each named (data set, output folder), `workers` at a time with one torch thread each (side by side
    they make more steps a second in all than one training on every core), their progress shown as one:
    "trainings", the steps of all of them."""
    done: dict[str, int] = {}

    def report(message: tuple[str, int, int]) -> None:
        done[message[0]] = message[1]
        progress("trainings", sum(done.values()), steps * len(runs))

    if workers <= 1 or len(runs) <= 1:
        for name, (data, out) in runs.items():
            _train_one(name, data, out, steps, seed, report)
        return
    ctx = get_context("spawn")
    with ctx.Manager() as manager, ctx.Pool(min(workers, len(runs)), initializer=one_torch_thread) as pool:
        messages = manager.Queue()
        pending = [pool.apply_async(_train_one, (name, data, out, steps, seed, messages.put))
                   for name, (data, out) in runs.items()]
        while pending:
            with contextlib.suppress(queue.Empty):
                report(messages.get(timeout=0.5))
            for finished in [r for r in pending if r.ready()]:
                finished.get()  # a training's error is raised here
                pending.remove(finished)


def _train_one(name: str, data: Path, out: Path, steps: int, seed: int,
               report: Callable[[tuple[str, int, int]], None]) -> None:
    """One training, its progress reported as (name, step, total)."""
    from funcanon.policy.train import train

    train(data, out, steps, seed, progress=lambda step, total, _loss: report((name, step, total)))


def one_torch_thread() -> None:
    """A pool worker's start (episodes, trainings): one torch thread, so that the pool's workers, one per core, do
    not each start a thread per core and fight over them (which makes a run several times slower)."""
    import torch

    torch.set_num_threads(1)


def episode(args: tuple[Path, str, str, str, int, str, float, float]) -> dict[str, Any]:
    """One closed-loop episode of (checkpoint, method, task, level, seed, tracker, noise m, noise deg), as a row."""
    from funcanon.policy.compiled import frozen_policy
    from funcanon.rollout.episode import run_policy_episode

    ckpt, method, task, level, seed, tracker, noise_m, noise_deg = args
    variant, monolithic = METHODS[method]
    r = run_policy_episode(frozen_policy(ckpt), task, level, seed, "test", tracker, noise_m, noise_deg, variant,
                           monolithic=monolithic)
    return {"method": method, "task": task, "level": level, "seed": seed, "tracker": tracker, "noise_m": noise_m,
            "success": r.success, "subtask_success": r.subtask_success, "failure": r.failure}


def cell(rows: list[dict[str, Any]], seeds: int) -> dict[str, Any]:
    """A table cell from its episodes' rows: success rate mean and std over the seeds (episode seed // 1000), and
    the reasons its episodes failed."""
    rates = [np.mean([r["success"] for r in rows if r["seed"] // 1000 == s]) for s in range(seeds)]
    return {"episodes": len(rows), "success_rate_mean": round(float(np.mean(rates)), 3),
            "success_rate_std": round(float(np.std(rates)), 3),
            "subtask_success_rate": subtask_rates([r["subtask_success"] for r in rows]),
            "failures": sorted({r["failure"] for r in rows if r["failure"]})}


def build(work: Path, plan: Plan, workers: int = 2, log: Callable[[str], None] = print,
          progress: Progress = _quiet) -> dict[str, Any]:
    """Run the plan: the checkpoints it needs (made where missing), then every episode, two at a time by default;
    returns the tables as one dict (`markdown` and `write` turn it into the files)."""
    check_work(work, plan)
    budget, methods, levels = plan.budget, plan.methods, plan.levels
    t_setup = time.perf_counter()
    built = checkpoints([m for m in methods if m not in plan.checkpoints], work, budget, workers, log=log,
                        progress=progress)
    ckpts = {m: plan.checkpoints.get(m) or built[m] for m in methods}
    seeds = [1000 * s + k for s in range(budget.seeds) for k in range(budget.episodes)]
    jobs = [(ckpts[m], m, t, lv, sd, "ground_truth", 0.0, 0.0) for m in methods for t in TASKS for lv in levels
            for sd in seeds]
    robust_rows = plan.robustness and "funcanon" in methods
    if robust_rows:
        jobs += [(ckpts["funcanon"], "funcanon", t, "pose", sd, tr, nm, nd) for t in TASKS for sd in seeds
                 for tr, nm, nd in (("ground_truth", 0.005, 3.0), ("depth", 0.0, 0.0))]
    log(f"{len(jobs)} episodes ...")
    t0 = time.perf_counter()
    rows = []
    with get_context("spawn").Pool(workers, initializer=one_torch_thread) as pool:
        for row in pool.imap(episode, jobs, chunksize=1):
            rows.append(row)
            progress("episodes", len(rows), len(jobs))
    clean = [r for r in rows if r["tracker"] == "ground_truth" and r["noise_m"] == 0.0]
    table1 = {f"{m}/{t}/{lv}": cell([r for r in clean if (r["method"], r["task"], r["level"]) == (m, t, lv)],
                                    budget.seeds)
              for m in methods for t in TASKS for lv in levels}
    table2 = {m: table1[f"{m}/{TABLE2}"] for m in methods if f"{m}/{TABLE2}" in table1}
    robust = {}
    for t in TASKS if robust_rows else ():
        if f"funcanon/{t}/pose" in table1:
            robust[f"{t}/clean"] = table1[f"funcanon/{t}/pose"]
        robust[f"{t}/noise_5mm_3deg"] = cell([r for r in rows if r["task"] == t and r["noise_m"] > 0], budget.seeds)
        robust[f"{t}/depth"] = cell([r for r in rows if r["task"] == t and r["tracker"] == "depth"], budget.seeds)
    return {"bench": "tables", "quick": budget == Budget.of(True),
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "budget": budget.__dict__,
            "checkpoints": {m: str(p) for m, p in ckpts.items()}, "seconds": round(time.perf_counter() - t0, 1),
            "setup_seconds": round(t0 - t_setup, 1), "table1": table1, "table2": table2, "robustness": robust}


def measured(result: dict[str, Any]) -> list[str]:
    """The methods with cells in the tables, in METHODS' order."""
    return [m for m in METHODS if any(k.startswith(f"{m}/") for k in result["table1"])]


def _rate(c: dict[str, Any] | None, std: bool = True) -> str:
    if c is None:
        return "not run"
    return f"{c['success_rate_mean']:.0%}" + (f" ± {c['success_rate_std']:.0%}" if std else "")


def markdown(result: dict[str, Any]) -> str:
    t1, b = result["table1"], result["budget"]
    lines = [f"# The paper's tables in sim ({result['date']}, quick={result['quick']})", "",
             f"{b['episodes']} episodes x {b['seeds']} seeds per cell; data sets of {b['base_demos']} base "
             f"demonstrations per task and {b['per_demo']} transfer per level, {b['train_steps']} training steps.", ""]
    if "setup_seconds" in result:  # a single run's; merged tables list their runs in tables.json
        lines += [f"Made in {result['setup_seconds'] + result['seconds']:.0f} s: {result['setup_seconds']:.0f} s of "
                  f"data sets and training, {result['seconds']:.0f} s of episodes.", ""]
    lines += ["## Table I: success rate (mean ± std over seeds)", "",
              "| method | " + " | ".join(f"{t} {lv}" for t in TASKS for lv in LEVELS) + " |",
              "|---|" + "---|" * (len(TASKS) * len(LEVELS))]
    methods = measured(result)
    for m in methods:
        lines.append(f"| {m} | " + " | ".join(_rate(t1.get(f"{m}/{t}/{lv}")) for t in TASKS for lv in LEVELS) + " |")
    lines += ["", "## Table II: pour (Pick, Pour) at category level", "", "| method | Sub1-SR | Sub2-SR | SR |",
              "|---|---|---|---|"]
    for m in methods:
        c = result["table2"].get(m)
        subs = [f"{s:.0%}" for s in c["subtask_success_rate"]] if c else ["not run"] * 2
        lines.append(f"| {m} | {subs[0]} | {subs[1]} | {_rate(c, std=False)} |")
    rb = result["robustness"]
    lines += ["", "## Robustness (FunCanon, pose level)", ""]
    if rb:
        lines += ["| task | clean | 5 mm / 3° noise | depth tracker |", "|---|---|---|---|"]
        lines += [f"| {t} | " + " | ".join(_rate(rb.get(f"{t}/{k}"), std=False)
                                          for k in ("clean", "noise_5mm_3deg", "depth")) + " |" for t in TASKS]
    else:
        lines.append("not run")
    return "\n".join(lines) + "\n"


def chart(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 3.8), dpi=100)
    cells = [f"{t}\n{lv}" for t in TASKS for lv in LEVELS]
    methods = measured(result)
    width = 0.8 / max(len(methods), 1)
    for k, m in enumerate(methods):
        cells_of = [result["table1"].get(f"{m}/{t}/{lv}") for t in TASKS for lv in LEVELS]
        vals = [c["success_rate_mean"] if c else np.nan for c in cells_of]  # a cell not run draws no bar
        stds = [c["success_rate_std"] if c else 0.0 for c in cells_of]  # over the seeds
        ax.bar(np.arange(len(cells)) + k * width, vals, width, yerr=stds, capsize=2, label=m)
    ax.set_xticks(np.arange(len(cells)) + 0.4 - width / 2, cells, fontsize=8)
    ax.set_ylabel("success rate (± std over seeds)")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def check_budget(earlier: dict[str, Any], budget: dict[str, Any]) -> None:
    """ValueError unless the earlier tables were made with `budget` (what `merge` needs; the CLI asks first)."""
    if earlier["budget"] != budget:
        raise ValueError(f"the tables there were made with another budget ({earlier['budget']}): add only runs of "
                         "the same episodes, seeds and training recipe, or write them to another --out")


def merge(earlier: dict[str, Any], run: dict[str, Any]) -> dict[str, Any]:
    """`run`'s cells added to an earlier result of the same budget, replacing the earlier cells of the methods it
    measured, so baselines can be run one at a time into one table; `runs` lists every run's command and commit."""
    check_budget(earlier, run["budget"])
    latest: dict[str, Any] = {k: run[k] for k in ("date", "command", "commit", "machine") if k in run}
    merged = {**earlier, **latest}
    for key in ("checkpoints", "table1", "table2", "robustness"):
        merged[key] = {**earlier[key], **run[key]}
    merged["seconds"] = round(earlier["seconds"] + run["seconds"], 1)
    merged.pop("setup_seconds", None)
    keys = ("command", "commit", "date", "seconds", "setup_seconds", "machine")
    before = earlier.get("runs") or [{k: earlier[k] for k in keys if k in earlier}]
    merged["runs"] = [*before, {k: run[k] for k in keys if k in run}]
    merged.pop("failures", None)  # a field of older results: the reasons are kept per cell now
    return merged


def existing(out: Path) -> dict[str, Any] | None:
    """The tables already written in `out`, if any."""
    path = out / "tables.json"
    return json.loads(path.read_text()) if path.exists() else None


def provenance(result: dict[str, Any]) -> str:
    """The command and commit that made the tables, one line each for merged tables' runs (their methods' cells
    come from different runs)."""
    runs = result.get("runs") or [result]
    lines = [f"`{r['command']}` at commit {r['commit']}"
             + (f" ({r['date']}, {r['seconds']:.0f} s of episodes)" if len(runs) > 1 else "")
             + (f"; {describe(r['machine'])}" if "machine" in r else "") for r in runs]
    return "".join(f"{'- ' if len(runs) > 1 else ''}{line}\n" for line in lines)


def write(result: dict[str, Any], out: Path, command: str, commit: str, earlier: dict[str, Any] | None = None
          ) -> dict[str, Any]:
    """tables.json, tables.md and tables.png in `out`, the run joining the `earlier` tables where given (see
    `merge`); returns what was written."""
    out.mkdir(parents=True, exist_ok=True)
    result = {**result, "command": command, "commit": commit}
    if earlier is not None:
        result = merge(earlier, result)
    (out / "tables.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "tables.md").write_text(markdown(result) + "\n" + provenance(result))
    chart(result, out / "tables.png")
    return result
