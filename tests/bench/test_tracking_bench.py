"""The tracking benchmark, small: both frame sizes, with and without the window, every object kept."""

from __future__ import annotations

from bench.tracking import markdown, measure


def test_the_tracking_bench_times_both_sizes_both_ways_and_loses_nothing() -> None:
    result = measure(frames=2)
    rows = result["rows"]
    assert [(r["width"], r["window"]) for r in rows] == [(320, False), (320, True), (640, False), (640, True)]
    assert all(r["observe_ms_p50"] > 0 and r["render_ms_p50"] > 0 and r["lost"] == 0 for r in rows)
    assert "640 x 480 | the window" in markdown(result)
