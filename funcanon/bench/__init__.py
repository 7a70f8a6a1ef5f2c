"""Benchmarks run from the CLI (`funcanon bench ...`) and bench/ scripts; `commit` and `machine` stamp their
results with the code and with how fast this (shared) CPU was while they ran."""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path
from typing import Any

PROBE_SHAPE = (16, 960, 192)  # (rows, inner, columns): the default UNet's widest convolution at batch 1, as a product


def commit(cwd: Path | None = None) -> str:
    """The short commit of the working tree (of `cwd`, else the current directory), or "unknown" outside git."""
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=cwd, capture_output=True, text=True)
    except OSError:
        return "unknown"
    return out.stdout.strip() or "unknown"


def machine_speed(seconds: float = 0.3) -> float:
    """G multiply-accumulates per second of one small matrix product (`PROBE_SHAPE`) on this process's torch
    threads: the median of five blocks. A shared machine's speed drifts by 3x over a day; this says which spell a
    result was measured on."""
    import torch

    rows, inner, cols = PROBE_SHAPE
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(rows, inner, generator=g), torch.randn(inner, cols, generator=g)
    for _ in range(50):
        torch.mm(a, b)
    rates = []
    for _ in range(5):
        n, t0 = 0, time.perf_counter()
        while (elapsed := time.perf_counter() - t0) < seconds / 5:
            for _ in range(20):
                torch.mm(a, b)
            n += 20
        rates.append(rows * inner * cols * n / elapsed / 1e9)
    return round(sorted(rates)[2], 2)


def machine(speed_before: float) -> dict[str, Any]:
    """The `machine` stamp of a result: the probe's speed when the run began (`speed_before`) and now, the torch
    threads and the CPUs."""
    import torch

    return {"gemm_gmacs_per_s": [speed_before, machine_speed()], "probe_shape": list(PROBE_SHAPE),
            "torch_threads": torch.get_num_threads(), "cpus": os.cpu_count()}


def describe(stamp: dict[str, Any]) -> str:
    """A `machine` stamp in words, for the results' Markdown."""
    start, end = stamp["gemm_gmacs_per_s"]
    return (f"the CPU's probe product ({'x'.join(map(str, stamp['probe_shape']))}, {stamp['torch_threads']} torch "
            f"threads) ran at {start:g} G MAC/s at the start and {end:g} at the end")
