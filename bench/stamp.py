"""What every benchmark's results carry and where they go: `commit` and `machine` stamp them with the code and
with how fast this (shared) CPU was while they ran; `results_dir` keeps a trial run apart from the recorded one."""

from __future__ import annotations

import argparse
import os
import subprocess
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RECORDED = ROOT / "bench" / "results"  # the latest recorded run of each benchmark, committed: bench/results/<bench>/

# (rows, inner, columns): the default UNet's convolutions at its three levels at batch 1, as products (16 poses
# and 64 channels, 8 and 128, 4 and 192; kernel 5). Small products are what a shared CPU's slow spells slow most.
PROBE_SHAPES = ((16, 320, 64), (8, 640, 128), (4, 960, 192))


def commit(cwd: Path | None = None) -> str:
    """The short commit of the working tree (of `cwd`, else the current directory), or "unknown" outside git."""
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=cwd, capture_output=True, text=True)
    except OSError:
        return "unknown"
    return out.stdout.strip() or "unknown"


def machine_speed(seconds: float = 0.3) -> float:
    """G multiply-accumulates per second of the small matrix products of `PROBE_SHAPES` on this process's torch
    threads (all their MACs over the sum of each one's median time). A shared machine's speed drifts by 2-3x over
    a day; this says which spell a result was measured on."""
    import torch

    g = torch.Generator().manual_seed(0)
    macs, total = 0, 0.0
    for rows, inner, cols in PROBE_SHAPES:
        a, b = torch.randn(rows, inner, generator=g), torch.randn(inner, cols, generator=g)
        for _ in range(50):
            torch.mm(a, b)
        calls = []
        for _ in range(5):
            n, t0 = 0, time.perf_counter()
            while (elapsed := time.perf_counter() - t0) < seconds / 5 / len(PROBE_SHAPES):
                for _ in range(10):
                    torch.mm(a, b)
                n += 10
            calls.append(elapsed / n)
        macs += rows * inner * cols
        total += sorted(calls)[2]
    return round(macs / total / 1e9, 2)


def machine(speed_before: float) -> dict[str, Any]:
    """The `machine` stamp of a result: the probe's speed when the run began (`speed_before`) and now, the torch
    threads and the CPUs."""
    import torch

    return {"gemm_gmacs_per_s": [speed_before, machine_speed()], "probe_shapes": [list(s) for s in PROBE_SHAPES],
            "torch_threads": torch.get_num_threads(), "cpus": os.cpu_count()}


def describe(stamp: dict[str, Any]) -> str:
    """A `machine` stamp in words, for the results' Markdown."""
    start, end = stamp["gemm_gmacs_per_s"]
    return (f"the CPU's probe products (the UNet's at batch 1, {stamp['torch_threads']} torch threads) ran at "
            f"{start:g} G MAC/s at the start and {end:g} at the end")


def add_output_options(ap: argparse.ArgumentParser, bench: str) -> None:
    """--record and --out, as every benchmark script takes them (`output` reads them)."""
    ap.add_argument("--record", action="store_true",
                    help=f"write the recorded results, bench/results/{bench}/ (what the docs quote)")
    ap.add_argument("--out", type=Path, help=f"where the results go instead [default: out/bench/{bench}]")


def output(args: argparse.Namespace, bench: str) -> Path:
    """The folder a script's run writes to (`add_output_options`), made where missing."""
    path = results_dir(bench, args.record, args.out)
    path.mkdir(parents=True, exist_ok=True)
    return path


def results_dir(bench: str, record: bool = False, out: Path | None = None) -> Path:
    """Where a run of `bench` writes: `out` where given; with `record`, `bench/results/<bench>/` (the figures the
    docs quote, replaced by this run); else `out/bench/<bench>/`, a trial that changes no recorded figure."""
    return out if out is not None else RECORDED / bench if record else Path("out") / "bench" / bench
