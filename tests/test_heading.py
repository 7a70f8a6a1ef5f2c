"""Facing the actor (funcanon.policy.heading): the turn, the data set's windows, and the two callers of the
policy — the executor's runner and the servers' batched policy — giving chunks that turn with the object."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from funcanon.objects import load_mesh, make_object
from funcanon.policy.config import PolicyConfig
from funcanon.policy.dataset import DataError, PolicyDataset, Step
from funcanon.policy.executor import PolicyRunner
from funcanon.policy.heading import face, facing, turn_cloud, turn_poses
from funcanon.policy.inference import BatchedPolicy, Chunk, ChunkRequest, CloudCache, MeshRegistry
from funcanon.policy.model import FuncDiffuser
from funcanon.transfer import matrix, rot6d

SMALL = PolicyConfig(n_points=64, down_dims=(16, 32), cloud_features=16, pose_features=16, verb_features=8,
                     face_actor=True)


def _poses(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rot6d(np.stack([matrix(rng.uniform(-0.3, 0.3, 3), Rotation.random(random_state=seed + k).as_quat())
                           for k in range(n)]))


def _about_z(degrees: float) -> np.ndarray:
    return Rotation.from_euler("z", degrees, degrees=True).as_matrix()


def test_facing_puts_the_actor_on_the_x_axis_and_turns_back() -> None:
    poses = _poses(3, 0)
    cloud = np.c_[np.random.default_rng(1).normal(size=(20, 3)), np.ones(20)]
    faced, faced_cloud, rot = face(poses, cloud)
    assert faced[-1, 1] == pytest.approx(0.0, abs=1e-12) and faced[-1, 0] == pytest.approx(np.hypot(*poses[-1, :2]))
    assert np.allclose(faced[:, 2], poses[:, 2]) and np.allclose(turn_poses(faced, rot.T), poses)
    # the actor keeps its place against the object: distances to every point and the turn between them
    assert np.allclose(np.linalg.norm(faced_cloud[:, None, :3] - faced[None, :, :3], axis=2),
                       np.linalg.norm(cloud[:, None, :3] - poses[None, :, :3], axis=2))
    assert np.allclose(faced_cloud[:, 3], 1.0) and np.allclose(turn_cloud(faced_cloud, rot.T), cloud)
    # an object standing at another heading gives the same faced observation
    turned = turn_poses(poses, _about_z(-70.0))
    again, again_cloud, _ = face(turned, turn_cloud(cloud, _about_z(-70.0)))
    assert np.allclose(again, faced) and np.allclose(again_cloud, faced_cloud)


def _step(symmetric: bool | None) -> Step:
    rel = _poses(6, 2).astype(np.float32)
    return Step("pour", rel, np.c_[np.ones(6), np.linspace(0, 1, 6)].astype(np.float32),
                np.zeros((64, 4), np.float32), np.c_[np.ones((64, 3)), np.ones(64)].astype(np.float32), symmetric)


def test_the_data_set_faces_the_actor_on_symmetric_objects_only() -> None:
    plain = PolicyDataset([_step(True)], replace(SMALL, face_actor=False), augment=False)[3]
    faced = PolicyDataset([_step(True)], SMALL, augment=False)[3]
    kept = PolicyDataset([_step(False)], SMALL, augment=False)[3]
    rot = facing(_step(True).relative[:1])  # the turn that faces where the actor stood at the step's start
    assert np.allclose(faced["poses"], turn_poses(plain["poses"], rot), atol=1e-6) and abs(rot[0, 1]) > 1e-3
    assert np.allclose(turn_poses(faced["actions"], rot.T), plain["actions"], atol=1e-5)
    assert not np.allclose(faced["object_points"], plain["object_points"])
    for k in ("poses", "actions", "object_points"):
        assert np.array_equal(kept[k], plain[k])
    with pytest.raises(DataError, match="symmetric"):
        PolicyDataset([_step(None)], SMALL)


@pytest.fixture(scope="module")
def cup(tmp_path_factory: pytest.TempPathFactory) -> tuple[MeshRegistry, str]:
    path: Path = tmp_path_factory.mktemp("mesh") / "cup.obj"
    make_object("cup", 1).mesh.export(path)
    registry = MeshRegistry()
    return registry, registry.add(load_mesh(path))


@pytest.mark.parametrize("face_actor", [True, False])
def test_chunks_turn_with_a_symmetric_object_when_the_policy_faces_the_actor(
        face_actor: bool, cup: tuple[MeshRegistry, str]) -> None:
    torch.manual_seed(0)
    model = FuncDiffuser(replace(SMALL, face_actor=face_actor)).eval()
    registry, key = cup
    batched = BatchedPolicy(model, CloudCache(registry, "functional", SMALL.n_points))
    poses = _poses(2, 3)
    cloud, symmetric = batched.clouds.cloud(key, "cup", "pour", "passive")
    actor = np.zeros((SMALL.n_points, 4), np.float32)
    assert symmetric
    turn = _about_z(40.0)  # the cup stood 40 degrees further round: the actor is seen 40 degrees back
    served, runner = [], []
    for p in (poses, turn_poses(poses, turn)):
        chunk = batched.answer([ChunkRequest(p.astype(np.float32), "pour", key, seed=5)])[0]
        assert isinstance(chunk, Chunk)
        served.append(np.c_[chunk.poses, chunk.gripper, chunk.progress])
        run = PolicyRunner(model, seed=5)
        runner.append(run.chunk(p, actor, cloud if p is poses else turn_cloud(cloud, turn), "pour", symmetric))
    # the runner is given the cloud turned with the cup: the same faced input, the same chunk turned; the server
    # samples the cup's cloud in its own frame, the same both times, which the turn of a symmetric cup nearly keeps
    for (first, second), atol in ((runner, 1e-4), (served, 5e-3)):
        assert np.allclose(turn_poses(first, turn), second, atol=atol) is face_actor
