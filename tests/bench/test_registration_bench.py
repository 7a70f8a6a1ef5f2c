"""The registration benchmark, small: one object at two headings, both ways, each registration scored."""

from __future__ import annotations

from bench.registration import WAYS, markdown, measure


def test_the_registration_bench_scores_both_ways_at_every_heading() -> None:
    result = measure(headings=2, objects=("watering can",))
    rows = result["rows"]
    assert [r["way"] for r in rows] == list(WAYS)
    assert all(len(r["frame_mm"]) == len(r["deg"]) == 2 and 0 <= r["right"] <= 2 and r["seconds_p50"] > 0
               for r in rows)
    assert rows[0]["right"] == 2  # the default finds the handle at 0 and 180 degrees (tests/sim/test_tracking.py)
    assert "| watering can | upright headings (default) | 2 of 2 |" in markdown(result)
