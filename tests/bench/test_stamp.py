"""What results carry and where they go (bench.stamp): the machine stamp (how fast the CPU was while a benchmark
ran) and the folder a run writes to."""

from __future__ import annotations

import math
from pathlib import Path

import torch

from bench.stamp import PROBE_SHAPES, describe, machine, machine_speed


def test_the_probe_measures_a_rate_and_the_stamp_says_when() -> None:
    speed = machine_speed(seconds=0.05)
    assert math.isfinite(speed) and speed > 0.01  # G MAC/s; a CPU this slow could not run the project at all
    stamp = machine(speed)
    assert stamp["gemm_gmacs_per_s"][0] == speed and stamp["gemm_gmacs_per_s"][1] > 0.01
    assert stamp["probe_shapes"] == [list(s) for s in PROBE_SHAPES]
    assert stamp["torch_threads"] == torch.get_num_threads()
    words = describe({**stamp, "gemm_gmacs_per_s": [8.25, 30.5]})
    assert "8.25 G MAC/s at the start and 30.5 at the end" in words and f"{torch.get_num_threads()} torch" in words


def test_a_run_writes_under_out_unless_it_is_recorded(tmp_path: Path) -> None:
    from bench.stamp import RECORDED, results_dir

    assert results_dir("gateway") == Path("out/bench/gateway")  # a trial: no committed figure changes
    assert results_dir("gateway", record=True) == RECORDED / "gateway" and RECORDED.name == "results"
    assert results_dir("gateway", record=True, out=tmp_path) == tmp_path
    assert not (tmp_path / "gateway").exists()  # nothing is made before a run writes
