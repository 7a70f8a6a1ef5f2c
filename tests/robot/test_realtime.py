"""The real-time scheduler helper (funcanon.robot.realtime): what it asks for, what it says, and that the
threads started after it inherit it (what the sim service relies on)."""

from __future__ import annotations

import os
import threading

import pytest

from funcanon.robot.realtime import run_realtime


def test_priority_zero_leaves_the_scheduler_alone_and_a_refusal_says_why(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[tuple[int, int, int]] = []
    monkeypatch.setattr(os, "sched_setscheduler", lambda pid, policy, p: calls.append((pid, policy, p.sched_priority)))
    assert run_realtime(0) == "normal scheduling" and calls == []
    assert run_realtime(5) == "SCHED_FIFO priority 5" and calls == [(0, os.SCHED_FIFO, 5)]

    def refuse(pid: int, policy: int, param: os.sched_param) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    said = run_realtime(5)
    assert said.startswith("normal scheduling") and "Operation not permitted" in said


def test_threads_started_after_it_run_under_sched_fifo_too() -> None:
    seen: dict[str, object] = {}

    def parent() -> None:  # a throwaway thread, so that the test's own thread keeps its scheduler
        seen["parent"] = run_realtime(1)
        if not str(seen["parent"]).startswith("SCHED_FIFO"):
            return
        child = threading.Thread(target=lambda: seen.update(child=os.sched_getscheduler(0)))
        child.start()
        child.join()

    t = threading.Thread(target=parent)
    t.start()
    t.join()
    if not str(seen["parent"]).startswith("SCHED_FIFO"):
        pytest.skip(f"this process may not use SCHED_FIFO: {seen['parent']}")
    assert seen["child"] == os.SCHED_FIFO
