"""The policy's inference API for servers (funcanon.policy.inference) and its in-process batcher
(funcanon.policy.batching), on a small randomly initialised policy."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest
import torch

from funcanon.objects import load_mesh, make_object
from funcanon.policy.batching import LocalBatcher
from funcanon.policy.config import PolicyConfig
from funcanon.policy.inference import Answer, BatchedPolicy, ChunkRequest, CloudCache, MeshRegistry, RequestError
from funcanon.policy.model import FuncDiffuser

SMALL = PolicyConfig(n_points=64, down_dims=(16, 32), cloud_features=16, pose_features=16, verb_features=8)
POSE = np.tile([0.1, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0], (2, 1))


class Store:
    """A dict with the byte store's get/set."""

    def __init__(self) -> None:
        self.data: dict[str, bytes] = {}

    def get(self, key: str) -> bytes | None:
        return self.data.get(key)

    def set(self, key: str, value: bytes, ttl_s: int | None = None) -> None:
        self.data[key] = value


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> tuple[BatchedPolicy, str, Store]:
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("mesh") / "cup.obj"
    make_object("cup", 1).mesh.export(path)
    registry = MeshRegistry()
    key = registry.add(load_mesh(path))
    store = Store()
    return BatchedPolicy(FuncDiffuser(SMALL).eval(), CloudCache(registry, "functional", SMALL.n_points, store)), \
        key, store


def test_a_chunk_has_the_horizon_and_batching_does_not_change_it(setup: tuple[BatchedPolicy, str, Store]) -> None:
    policy, key, _ = setup
    requests = [ChunkRequest(POSE + 0.01 * k, "grasp", key, seed=k) for k in range(6)]
    alone = [policy.answer([r])[0] for r in requests]
    together = policy.answer(requests)
    for a, b in zip(alone, together, strict=True):
        assert isinstance(a, Answer) and isinstance(b, Answer)
        assert a.chunk.poses.shape == (SMALL.horizon, 9)
        assert a.chunk.gripper.shape == a.chunk.progress.shape == (SMALL.horizon,)
        assert np.allclose(a.chunk.poses, b.chunk.poses, atol=1e-4) and b.batch_size == 6 and a.batch_size == 1
    assert not np.allclose(together[0].chunk.poses, together[1].chunk.poses)  # type: ignore[union-attr]
    assert policy.batch_sizes[6] >= 1


def test_clouds_are_aligned_once_and_shared_through_the_store(setup: tuple[BatchedPolicy, str, Store]) -> None:
    policy, key, store = setup
    policy.answer([ChunkRequest(POSE, "pour", key, actor_key=key)])
    names = [k for k in store.data if key in k and ":pour:" in k]
    assert len(names) == 2  # one per role
    other = CloudCache(MeshRegistry(), "functional", SMALL.n_points, store)  # knows no mesh, only the store
    assert other.cloud(key, None, "pour", "passive").shape == (SMALL.n_points, 4)


@pytest.mark.parametrize(("change", "needle", "code"), [
    ({"poses": POSE[:1]}, "2 x 9", "invalid"),
    ({"poses": np.where(np.eye(2, 9) > 0, np.nan, POSE)}, "NaN", "invalid"),
    ({"poses": np.zeros((2, 9))}, "rot6d", "invalid"),
    ({"verb": "juggle"}, "unknown verb", "invalid"),
    ({"object_key": "not-a-key"}, "not a mesh key", "invalid"),
    ({"object_key": "0" * 64}, "no mesh stored under key " + "0" * 64, "not_found"),
])
def test_bad_requests_fail_alone(setup: tuple[BatchedPolicy, str, Store], change: dict[str, object], needle: str,
                                 code: str) -> None:
    policy, key, _ = setup
    fields: dict[str, object] = {"poses": POSE, "verb": "grasp", "object_key": key, **change}
    good = ChunkRequest(POSE, "grasp", key)
    out = policy.answer([good, ChunkRequest(**fields), good])  # type: ignore[arg-type]
    assert isinstance(out[0], Answer) and isinstance(out[2], Answer)
    assert isinstance(out[1], RequestError) and needle in str(out[1]) and out[1].code == code


def test_a_request_that_breaks_the_model_fails_alone(setup: tuple[BatchedPolicy, str, Store],
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    policy, key, _ = setup
    sample = policy.model.sample

    def fragile(obs, generator=None, noise=None):  # type: ignore[no-untyped-def]
        if (obs.poses[:, 0, 0] > 5).any():
            raise RuntimeError("boom")
        return sample(obs, generator, noise)

    monkeypatch.setattr(policy.model, "sample", fragile)
    bad = POSE.copy()
    bad[:, 0] = 9.0
    out = policy.answer([ChunkRequest(POSE, "grasp", key), ChunkRequest(bad, "grasp", key)])
    assert isinstance(out[0], Answer) and isinstance(out[1], RuntimeError)


def test_the_local_batcher_batches_concurrent_requests(setup: tuple[BatchedPolicy, str, Store]) -> None:
    policy, key, _ = setup

    async def run() -> list[Answer]:
        async with LocalBatcher(policy, max_batch=8) as batcher:
            results = await asyncio.gather(*[batcher.predict(ChunkRequest(POSE, "grasp", key, seed=k), 30)
                                             for k in range(20)])
            with pytest.raises(RequestError, match="unknown verb"):
                await batcher.predict(ChunkRequest(POSE, "juggle", key), 30)
            return list(results)

    policy.batch_sizes.clear()
    results = asyncio.run(run())
    assert len(results) == 20 and max(r.batch_size for r in results) > 1
    assert max(policy.batch_sizes) <= 8 and sum(k * v for k, v in policy.batch_sizes.items()) == 20
    alone = policy.answer([ChunkRequest(POSE, "grasp", key, seed=3)])[0]
    assert np.allclose(results[3].chunk.poses, alone.chunk.poses, atol=1e-4)  # type: ignore[union-attr]


def test_a_mesh_is_registered_under_its_sha256(tmp_path: Path) -> None:
    from funcanon.objects import normalize

    with pytest.raises(ValueError, match="SHA-256"):
        MeshRegistry().add(normalize(make_object("cup", 0).mesh, "", "cup"))


def test_a_frozen_unet_samples_the_same_chunks() -> None:
    torch.manual_seed(1)
    model = FuncDiffuser(SMALL).eval()
    obs_args = (torch.randn(3, 2, 9), torch.randn(3, 64, 4) * 0.05, torch.randn(3, 64, 4) * 0.05, torch.randn(3, 384))
    from funcanon.policy.model import Observation

    noise = torch.randn(3, SMALL.horizon, 11)
    eager = model.sample(Observation(*obs_args), noise=noise)
    keys = set(model.state_dict())
    model.freeze_for_inference()
    assert model._frozen_unet is not None and set(model.state_dict()) == keys
    assert torch.allclose(model.sample(Observation(*obs_args), noise=noise), eager, atol=1e-4)
