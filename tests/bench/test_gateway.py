"""`funcanon bench gateway`'s summary of its runs: medians over the loops that ran, None where unmeasured; the
scenes it runs them on."""

from __future__ import annotations

from typing import Any

import pytest

from bench.gateway import parse_scenes, summarise


def _task(status: str, seconds: float, rate: float | None, jitter: float | None) -> dict[str, Any]:
    return {"status": status, "failure": None if status == "succeeded" else "why", "seconds": seconds,
            "command_rate_hz": rate, "jitter_p99_ms": jitter}


def test_the_figures_are_medians_over_the_pours_whose_loop_ran_and_are_rounded() -> None:
    tasks = [_task("succeeded", 16.0, 99.81, 1.23456), _task("failed", 20.0, 98.0, 4.0),
             _task("failed", 3.0, None, None), _task("failed", 18.0, 100.0, 2.0)]  # a grasp failed before its loop
    out = summarise(tasks, [3.5, 4.6001], 4.8002339999584365, 100.0, 200.0)
    assert out["command_rate_hz"] == 99.8 and out["jitter_p99_ms"] == 2.0  # medians of the three loops
    assert out["e2e_seconds"] == 17.0 and out["e2e_success"] == 0.25  # over all four pours
    assert out["watchdog_hold_ms"] == 4.6 and out["estop_ms"] == 4.8
    assert out["rate_hz"] == 100.0 and out["watchdog_ms"] == 200.0 and out["e2e_runs"] == tasks


def test_figures_that_were_not_measured_are_none_not_an_error() -> None:
    out = summarise([_task("failed", 3.0, None, None)], [], None, 100.0, 200.0)
    assert out["command_rate_hz"] is None and out["jitter_p99_ms"] is None
    assert out["watchdog_hold_ms"] is None and out["estop_ms"] is None and out["e2e_success"] == 0.0


def test_the_scenes_are_a_seed_a_range_or_a_list() -> None:
    assert parse_scenes("5") == [5] and parse_scenes("0-3") == [0, 1, 2, 3] and parse_scenes("0,3,7") == [0, 3, 7]
    assert parse_scenes("1-2,7") == [1, 2, 7]
    for bad in ("seven", "3-", "9-0", "-1", ""):
        with pytest.raises(ValueError, match="--scenes"):
            parse_scenes(bad)
