"""The offline MiniLM embeddings: unit vectors, and a pool worker that embeds leaves nothing behind."""

from __future__ import annotations

from multiprocessing import get_context

import numpy as np

from funcanon.text_embedding import embed


def _registered_while_embedding(text: str) -> list[str]:
    """In a spawned worker: the names handed to Python's resource tracker while `text` is embedded."""
    import multiprocessing.resource_tracker as tracker

    names: list[str] = []
    register = tracker.register

    def spy(name: str, rtype: str) -> None:
        names.append(f"{rtype} {name}")
        register(name, rtype)

    tracker.register = spy
    try:
        embed([text])
    finally:
        tracker.register = register
    return names


def test_embeddings_are_unit_vectors_and_the_same_text_the_same_vector() -> None:
    vecs = embed(["pour", "grasp", "pour"])
    assert vecs.shape == (3, 384) and np.allclose(np.linalg.norm(vecs, axis=1), 1.0, atol=1e-5)
    assert np.array_equal(vecs[0], vecs[2]) and not np.allclose(vecs[0], vecs[1])
    assert embed([]).shape == (0, 384)


def test_a_pool_worker_that_embeds_makes_no_semaphore_to_leak() -> None:
    # sentence-transformers draws a hidden tqdm bar per call, and tqdm's default lock was a named semaphore: a pool
    # worker terminated with its pool (the tables' episodes) left it behind, and the resource tracker warned of
    # leaked semaphores at exit (one run in two)
    with get_context("spawn").Pool(1) as pool:
        assert pool.apply(_registered_while_embedding, ("pour",)) == []
