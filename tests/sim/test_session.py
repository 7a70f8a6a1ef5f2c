"""Sim sessions: isolated worlds per session, commands, success, idle reclaim, clear errors."""

from __future__ import annotations

import time

import numpy as np
import pytest

from funcanon.sim.session import SessionNotFound, SessionPool


def test_sessions_are_isolated_and_reclaimed() -> None:
    pool = SessionPool(max_sessions=2, idle_timeout_s=3.0)
    a = pool.create("put_in", "pose", seed=1)
    b = pool.create("put_in", "pose", seed=2)
    assert a.id != b.id and a.world.client != b.world.client
    with pytest.raises(OverflowError, match="in use"):
        pool.create("put_in")
    a.command_pose(np.array([0.1, 0.1, 0.3]), np.array([1.0, 0.0, 0.0, 0.0]))
    a.step(240)
    assert np.linalg.norm(np.array(a.observe().ee_position) - [0.1, 0.1, 0.3]) < 0.02
    assert b.observe().step != a.observe().step
    time.sleep(3.2)
    assert pool.reap() == 2 and len(pool) == 0
    with pytest.raises(SessionNotFound, match="reclaimed"):
        pool.get(a.id)


def test_success_needs_the_task_done() -> None:
    pool = SessionPool()
    s = pool.create("pour", "pose", seed=0)
    s.step(24)
    assert s.success() == [False, False] and s.shortfall() == "the mug was never held"
    names = {o.role: o.name for o in s.observe().objects}
    assert names == {"actor": "mug", "target": "bowl"}
    pool.close(s.id)
    with pytest.raises(SessionNotFound):
        pool.close(s.id)


def test_bad_commands_are_refused() -> None:
    pool = SessionPool()
    s = pool.create("water")
    with pytest.raises(ValueError, match="finite"):
        s.command_pose(np.array([np.nan, 0, 0.3]), np.array([1.0, 0, 0, 0]))
    with pytest.raises(ValueError, match="steps"):
        s.step(0)
    with pytest.raises(ValueError, match="unknown task"):
        pool.create("juggle")
    with pytest.raises(ValueError, match="unknown level"):
        pool.create("pour", "planet")
    pool.close_all()
