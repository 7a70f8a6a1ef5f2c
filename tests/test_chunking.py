"""Which poses of the policy's chunks are carried out, and when a step is done (funcanon.policy.chunking)."""

from __future__ import annotations

import numpy as np
import pytest

from funcanon.policy.chunking import ActionChunk, ChunkFollower


def chunk(progress_from: float, progress_to: float, tag: float, horizon: int = 16) -> ActionChunk:
    """A chunk whose poses all carry `tag` in x and whose progress runs linearly between the two."""
    c = np.zeros((horizon, 11))
    c[:, 0], c[:, 10] = tag, np.linspace(progress_from, progress_to, horizon)
    return ActionChunk.from_array(c)


def test_chunks_are_carried_out_in_turn_until_the_progress_passes_point_nine() -> None:
    f = ChunkFollower(8)
    part = f.next(chunk(0.0, 0.3, tag=1.0))
    assert len(part) == 8 and part.poses.shape == (8, 9) and np.all(part.poses[:, 0] == 1.0) and not f.done
    part = f.next(chunk(0.15, 0.45, tag=2.0))  # it agrees with what the first chunk predicted for the moment
    assert np.all(part.poses[:, 0] == 2.0) and not f.done and f.leaps == 0
    late = ChunkFollower(8)
    late.next(chunk(0.6, 0.9, tag=1.0))
    part = late.next(chunk(0.85, 1.0, tag=2.0))
    assert np.all(part.poses[:, 0] == 2.0) and late.done


def test_a_chunk_that_leaps_to_the_end_is_set_aside_once_for_the_rest_of_the_previous_plan() -> None:
    f = ChunkFollower(8)
    first = chunk(0.0, 0.3, tag=1.0)
    f.next(first)
    part = f.next(chunk(0.9, 1.0, tag=2.0))  # drawn from the step's end while the step is under way
    assert np.all(part.poses[:, 0] == 1.0) and np.allclose(part.progress, first.progress[8:])
    assert f.leaps == 1 and not f.done
    part = f.next(chunk(0.9, 1.0, tag=3.0))  # once only: the same leap again is believed
    assert np.all(part.poses[:, 0] == 3.0) and f.done and f.leaps == 1


def test_the_first_chunk_is_never_set_aside_and_a_short_horizon_has_no_fallback() -> None:
    f = ChunkFollower(8)
    f.next(chunk(0.95, 1.0, tag=1.0))
    assert f.done
    g = ChunkFollower(6)
    g.next(chunk(0.0, 0.2, tag=1.0, horizon=10))  # 10 poses hold no next 6 to fall back on
    part = g.next(chunk(0.95, 1.0, tag=2.0, horizon=10))
    assert np.all(part.poses[:, 0] == 2.0) and g.done and g.leaps == 0


def test_ahead_is_the_rest_of_the_plan_being_followed_after_the_part() -> None:
    f = ChunkFollower(8)
    first = chunk(0.0, 0.3, tag=1.0)
    f.next(first)
    assert np.array_equal(f.ahead().poses, first.poses[8:])  # the chunk's own poses after its part
    f.next(chunk(0.9, 1.0, tag=2.0))  # set aside: the part is the first chunk's 8-15, and ahead its last pose held
    ahead = f.ahead()
    assert len(ahead) == 8 and np.all(ahead.poses == first.poses[-1]) and np.all(ahead.progress == first.progress[-1])


def test_ahead_before_any_chunk_says_so() -> None:
    with pytest.raises(RuntimeError, match="no chunk"):
        ChunkFollower(8).ahead()


def test_a_chunk_is_made_from_the_model_s_rows_and_refuses_any_other_shape() -> None:
    rows = np.arange(16 * 11, dtype=float).reshape(16, 11)
    c = ActionChunk.from_array(rows)
    assert c.poses.shape == (16, 9) and np.array_equal(c.gripper, rows[:, 9])
    assert np.array_equal(c.progress, rows[:, 10])
    assert len(c[:4].then(c[4:6])) == 6
    with pytest.raises(ValueError, match="horizon, 11"):
        ActionChunk.from_array(np.zeros((16, 10)))
