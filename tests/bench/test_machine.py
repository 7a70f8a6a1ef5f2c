"""The results' machine stamp (`funcanon.bench.machine`): how fast the CPU was while a benchmark ran."""

from __future__ import annotations

import math

import torch

from funcanon.bench import PROBE_SHAPES, describe, machine, machine_speed


def test_the_probe_measures_a_rate_and_the_stamp_says_when() -> None:
    speed = machine_speed(seconds=0.05)
    assert math.isfinite(speed) and speed > 0.01  # G MAC/s; a CPU this slow could not run the project at all
    stamp = machine(speed)
    assert stamp["gemm_gmacs_per_s"][0] == speed and stamp["gemm_gmacs_per_s"][1] > 0.01
    assert stamp["probe_shapes"] == [list(s) for s in PROBE_SHAPES]
    assert stamp["torch_threads"] == torch.get_num_threads()
    words = describe({**stamp, "gemm_gmacs_per_s": [8.25, 30.5]})
    assert "8.25 G MAC/s at the start and 30.5 at the end" in words and f"{torch.get_num_threads()} torch" in words
