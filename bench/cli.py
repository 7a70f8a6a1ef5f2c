"""`funcanon bench ...`: the benchmarks that need the whole pipeline (the paper's tables, the policy service under
load, the gateway end to end), added to the `funcanon` command line by this package's entry point."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from bench.stamp import commit, describe, machine, machine_speed, results_dir
from funcanon.console import fail, split_names
from funcanon.policy.config import DEFAULT_CKPT

bench_app = typer.Typer(help="Benchmarks that need the whole pipeline.", no_args_is_help=True)


@bench_app.command("tables")
def bench_tables(
    record: Annotated[bool, typer.Option(help="write the recorded tables: bench/results/tables/ (with --quick "
                                              "bench/results/tables_quick/)")] = False,
    out: Annotated[Path | None, typer.Option(help="where the tables go instead [default: out/bench/tables, with "
                                                  "--quick out/bench/tables_quick]")] = None,
    work: Annotated[Path | None, typer.Option(help="data sets and checkpoints, made where missing [default: "
                                                   "bench/work, with --quick bench/work/quick]")] = None,
    quick: Annotated[bool, typer.Option(help="small data sets, short training, 3 episodes per cell")] = False,
    methods: Annotated[str, typer.Option(help="comma-separated")] = "funcanon,geom-only,no-func-frame,monolithic",
    levels: Annotated[str, typer.Option(help="comma-separated")] = "pose,instance,category",
    episodes: Annotated[int | None, typer.Option(min=1, help="episodes per seed and cell (else the budget's)")] = None,
    seeds: Annotated[int | None, typer.Option(min=1, help="seeds per cell (else the budget's)")] = None,
    ckpt: Annotated[list[str] | None, typer.Option(help="METHOD=PATH: use this checkpoint for METHOD (repeatable)")
                    ] = None,
    robustness: Annotated[bool, typer.Option(help="the tracker-noise and depth-tracker rows")] = True,
    workers: Annotated[int, typer.Option(min=1, help="processes")] = 2,
    add: Annotated[bool, typer.Option(help="add this run's methods to the tables already in --out (same budget)")
                   ] = False,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """Table I, Table II and the robustness rows, as Markdown, JSON and a bar chart; all of them, or the methods
    and levels asked for (with --add, into the tables of earlier runs)."""
    import shlex

    from bench.tables import Budget, Plan, build, check_budget, check_work, existing, markdown, write
    from funcanon.progress import LoggedProgress

    # a quick run keeps its own files: its checkpoints are not the full recipe's, its tables not the committed ones
    out = results_dir("tables_quick" if quick else "tables", record, out)
    work = work or Path("bench/work/quick" if quick else "bench/work")
    given = {}
    for item in ckpt or []:
        method, sep, path = item.partition("=")
        if not sep or not path:
            fail(f"--ckpt takes METHOD=PATH, got '{item}'")
        given[method.strip()] = Path(path)
    try:
        plan = Plan(Budget.of(quick), tuple(split_names(methods) or []), tuple(split_names(levels) or []),
                    robustness, given).with_episodes(episodes, seeds)
    except ValueError as e:
        fail(str(e))
    earlier = existing(out) if add else None
    try:
        check_work(work, plan)
    except ValueError as e:
        fail(str(e))
    try:
        if earlier is not None:
            check_budget(earlier, plan.budget.__dict__)  # before hours of work, not after
    except ValueError as e:
        fail(f"--add: {e}")
    speed = machine_speed()
    with LoggedProgress() as bar:
        job = bar.add_task("tables", total=None)
        result = build(work, plan, workers, bar.console.print,
                       lambda what, done, total: bar.update(job, description=what, completed=done, total=total))
    result["machine"] = machine(speed)
    sha = commit()
    written = write(result, out, shlex.join(["funcanon", *sys.argv[1:]]), sha, earlier)
    shown = written if earlier is not None else result  # with --add: the whole table, this run's cells among them
    typer.echo(json.dumps(shown) if as_json else markdown(shown))


@bench_app.command("serve")
def bench_serve(
    clients: Annotated[str, typer.Option(help="client counts, comma-separated")] = "1,8,32,64",
    duration: Annotated[float, typer.Option(min=1, help="seconds per client count")] = 20.0,
    workers: Annotated[int, typer.Option(min=1, help="policy worker processes")] = 2,
    kill: Annotated[bool, typer.Option(help="also run with one of two workers killed half-way")] = True,
    ckpt: Annotated[Path | None, typer.Option(help="policy checkpoint; default: the project's")] = None,
    record: Annotated[bool, typer.Option(help="write the recorded results: bench/results/serve/")] = False,
    out: Annotated[Path | None, typer.Option(help="where serve.json and serve.md go instead [default: "
                                                  "out/bench/serve]")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """The policy service under load: throughput, latency and batch sizes per client count, batched and with
    max_batch=1. Starts a private Redis unless FUNCANON_REDIS_URL is set, the front-end and the workers."""
    import os
    import tempfile

    try:
        counts = sorted({int(c) for c in clients.split(",") if c.strip()})
    except ValueError:
        fail(f"--clients takes whole numbers separated by commas, not '{clients}'")
    if not counts or min(counts) < 1:
        fail("--clients needs at least one count of 1 or more")
    if ckpt is not None and not ckpt.is_file():
        fail(f"no checkpoint at {ckpt}")
    from bench.serve import markdown, run, summary

    def log(message: str) -> None:
        typer.echo(message, err=True)

    speed = machine_speed()
    with tempfile.TemporaryDirectory(prefix="funcanon-serve-") as work:
        result = run(counts, duration, Path(work), ckpt or DEFAULT_CKPT, workers,
                     os.environ.get("FUNCANON_REDIS_URL"), kill, log)
    result["summary"] = summary(result)
    sha = commit()
    command = f"funcanon bench serve --clients {clients} --duration {duration:g} --workers {workers}"
    result.update(command=command, commit=sha, cpu_count=os.cpu_count(), machine=machine(speed))
    out = results_dir("serve", record, out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "serve.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "serve.md").write_text(f"# Policy serving (`{command}`, commit {result['commit']})\n\n"
                                  f"{markdown(result)}\n\nSummary: {json.dumps(result['summary'])}\n\n"
                                  f"While it ran, {describe(result['machine'])}.\n")
    typer.echo(json.dumps(result) if as_json else markdown(result))


@bench_app.command("gateway")
def bench_gateway(
    runs: Annotated[int, typer.Option(min=1, help="pour tasks end to end")] = 3,
    scenes: Annotated[str, typer.Option(help="the sim scenes' seeds, cycled through the runs: 5 (the issue's "
                                             "task), 0-9 or 0,3,7")] = "5",
    port_offset: Annotated[int, typer.Option(min=0, max=15000, help="added to the compose file's ports")] = 12000,
    record: Annotated[bool, typer.Option(help="write the recorded results: bench/results/gateway/")] = False,
    out: Annotated[Path | None, typer.Option(help="where gateway.json and gateway.md go instead [default: "
                                                  "out/bench/gateway]")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """The gateway on the launched stack: command rate and jitter to the driver, watchdog and e-stop latency, and
    a pour end to end over the services (wall time, success)."""

    from bench.gateway import parse_scenes, run
    from services.stack import StackError

    try:
        seeds = parse_scenes(scenes)
    except ValueError as e:
        fail(str(e))
    speed = machine_speed()
    try:
        result = run(runs, port_offset, log=lambda m: typer.echo(m, err=True), scenes=seeds)
    except StackError as e:
        fail(str(e))
    sha = commit()
    command = f"funcanon bench gateway --runs {runs}" + (f" --scenes {scenes}" if scenes != "5" else "")
    result.update(command=command, commit=sha, machine=machine(speed))
    out = results_dir("gateway", record, out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "gateway.json").write_text(json.dumps(result, indent=1) + "\n")
    keys = ("command_rate_hz", "jitter_p99_ms", "watchdog_hold_ms", "estop_ms", "e2e_seconds", "e2e_success")
    table = "\n".join(["| measure | value |", "|---|---|", *[f"| {k} | {result[k]} |" for k in keys]])
    runs_md = "\n".join(f"- run {i + 1} (scene {r['scene_seed']}, policy seed {r['policy_seed']}): {r['status']} "
                         f"in {r['seconds']} s ({r['failure'] or 'ok'})"
                         for i, r in enumerate(result["e2e_runs"]))
    served = result["policy_checkpoint"]
    (out / "gateway.md").write_text(f"# Gateway (`{result['command']}`, commit {result['commit']})\n\n{table}\n\n"
                                    f"{runs_md}\n\nThe policy served: `{served['path']}` (SHA-256 "
                                    f"{served['sha256'][:12]}…). While it ran, {describe(result['machine'])}.\n")
    typer.echo(json.dumps(result) if as_json else table)


def register(app: typer.Typer) -> None:
    app.add_typer(bench_app, name="bench")
