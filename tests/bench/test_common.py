"""The benchmarks' shared helpers."""

from __future__ import annotations

from multiprocessing import get_context

from bench.common import mapped


def _square(x: int) -> int:
    return x * x


def test_mapped_keeps_the_order_of_the_jobs() -> None:
    with get_context("spawn").Pool(2) as pool:
        assert mapped(pool, _square, list(range(7)), "squares") == [x * x for x in range(7)]
