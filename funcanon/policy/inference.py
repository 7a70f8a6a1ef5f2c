"""The policy's inference API for servers: requests name their meshes by key and are checked one by one, then
answered together in one batched sampling. Each answer comes from its own seeded noise, so batching never
changes it. A request that breaks the model is isolated from the rest of its batch."""

from __future__ import annotations

import io
import time
from collections import Counter, OrderedDict
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch

from funcanon.objects.mesh_io import MESH_KEY, NormalizedMesh
from funcanon.policy.chunking import ActionChunk
from funcanon.policy.config import ACTION_DIM, POSE_DIM
from funcanon.policy.model import FuncDiffuser, Observation
from funcanon.policy.perception import cloud_in_frame, gripper_cloud, perceive
from funcanon.policy.verbs import verb_embedding
from funcanon.schemas import VERBS


class RequestError(ValueError):
    """A request the policy cannot answer: `code` is "invalid" (bad values) or "not_found" (unknown mesh key)."""

    def __init__(self, message: str, code: str = "invalid") -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class ChunkRequest:
    """One observation: the last obs_horizon relative poses (position + rot6d) and what they are poses of."""

    poses: np.ndarray  # (obs_horizon, 9)
    verb: str
    object_key: str
    actor_key: str = ""  # empty: the robot's gripper
    object_category: str | None = None
    actor_category: str | None = None
    seed: int = 0


@dataclass(frozen=True)
class Answer:
    """A request's chunk, with the batch it was sampled in and how long that batch took."""

    chunk: ActionChunk
    batch_size: int
    compute_ms: float


class MeshSource(Protocol):
    def mesh(self, key: str) -> NormalizedMesh | None: ...


class ByteCache(Protocol):
    def get(self, key: str) -> bytes | None: ...
    def set(self, key: str, value: bytes, ttl_s: int | None = None) -> None: ...


class AlignedSource(Protocol):
    """Alignments made elsewhere (the aligner's cache): for (mesh key, category, verb, role), the functional frame
    (4 x 4, the mesh's coordinates) and its surface sample with the functional mask, or None where there is none."""

    def surface(self, key: str, category: str | None, verb: str, role: str
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None: ...


class MeshRegistry:
    """Meshes held in this process by key: the embedded default's MeshSource."""

    def __init__(self) -> None:
        self.meshes: dict[str, NormalizedMesh] = {}

    def add(self, mesh: NormalizedMesh) -> str:
        if not MESH_KEY.match(mesh.sha256):
            raise ValueError("a mesh is registered under its SHA-256: load it with funcanon.objects.load_mesh")
        self.meshes[mesh.sha256] = mesh
        return mesh.sha256

    def mesh(self, key: str) -> NormalizedMesh | None:
        return self.meshes.get(key)


def _npy(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    return buf.getvalue()


class CloudCache:
    """Clouds in functional frames per (mesh key, category, verb, role): taken from an alignment made already
    (`aligned`, for functional frames: the aligner's, so the mesh is not aligned twice) or aligned here, kept in
    memory (LRU) and, with a `store`, shared by every process that uses the same store (the aligner's Redis)."""

    def __init__(self, meshes: MeshSource, variant: str, n_points: int, store: ByteCache | None = None,
                 items: int = 256, aligned: AlignedSource | None = None) -> None:
        self.meshes, self.variant, self.n_points, self.store, self.items = meshes, variant, n_points, store, items
        self.aligned = aligned if variant == "functional" else None  # the aligner aligns in functional frames
        self.local: OrderedDict[str, np.ndarray] = OrderedDict()
        self.aligned_here = 0  # clouds this cache had to align for itself

    def cloud(self, key: str, category: str | None, verb: str, role: str) -> np.ndarray:
        if not key:
            if role == "passive":
                raise RequestError("the object's mesh key is empty: only the actor may be the gripper")
            return gripper_cloud(self.n_points)
        name = f"policy:cloud:{self.variant}:{self.n_points}:{key}:{category or ''}:{verb}:{role}"
        if name in self.local:
            self.local.move_to_end(name)
            return self.local[name]
        stored = self.store.get(name) if self.store is not None else None
        if stored is not None:
            cloud = np.load(io.BytesIO(stored), allow_pickle=False)
        else:
            cloud = self._made(key, category, verb, role)
            if self.store is not None:
                self.store.set(name, _npy(cloud))
        self.local[name] = cloud
        while len(self.local) > self.items:
            self.local.popitem(last=False)
        return cloud


    def _made(self, key: str, category: str | None, verb: str, role: str) -> np.ndarray:
        surface = None if self.aligned is None else self.aligned.surface(key, category, verb, role)
        if surface is not None:
            frame, points, mask = surface
            return cloud_in_frame(points, frame, mask, self.n_points)
        mesh = self.meshes.mesh(key)
        if mesh is None:
            raise RequestError(f"no mesh stored under key {key}: upload it to the aligner first", "not_found")
        self.aligned_here += 1
        return perceive(mesh, category, verb, role, self.variant, self.n_points).cloud.astype(np.float32)


def check(request: ChunkRequest, obs_horizon: int) -> None:
    """Raise RequestError for values the policy cannot take: wrong shape, NaN or infinite values, a degenerate
    rotation, an unknown verb, a malformed mesh key."""
    poses = np.asarray(request.poses)
    if poses.shape != (obs_horizon, POSE_DIM):
        raise RequestError(f"relative_pose needs {obs_horizon} x {POSE_DIM} values (position + rot6d per "
                           f"observation), got {poses.size}")
    if not np.isfinite(poses).all():
        raise RequestError("relative_pose has NaN or infinite values")
    if (np.linalg.norm(poses[:, 3:6], axis=1) < 1e-6).any() or (np.linalg.norm(poses[:, 6:9], axis=1) < 1e-6).any():
        raise RequestError("relative_pose has a rotation whose rot6d columns are zero")
    if request.verb not in VERBS:
        raise RequestError(f"unknown verb '{request.verb}': choose one of {', '.join(VERBS)}")
    for name, key in (("object_mesh_key", request.object_key), ("actor_mesh_key", request.actor_key)):
        if key and not MESH_KEY.match(key):
            raise RequestError(f"{name} '{key[:80]}' is not a mesh key (64 hex digits of SHA-256)")
    if not request.object_key:
        raise RequestError("object_mesh_key is empty")


class BatchedPolicy:
    """One model, many callers: `answer` takes a batch of requests and returns, in order, an Answer or the error for
    each. `batch_sizes` counts the forward passes by size."""

    def __init__(self, model: FuncDiffuser, clouds: CloudCache) -> None:
        self.model, self.clouds = model, clouds
        self.device = next(model.parameters()).device
        self.batch_sizes: Counter[int] = Counter()

    @property
    def obs_horizon(self) -> int:
        return self.model.config.obs_horizon

    def _inputs(self, r: ChunkRequest) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, torch.Tensor]:
        check(r, self.obs_horizon)
        actor = self.clouds.cloud(r.actor_key, r.actor_category, r.verb, "active")
        obj = self.clouds.cloud(r.object_key, r.object_category, r.verb, "passive")
        gen = torch.Generator().manual_seed(int(r.seed))
        noise = torch.randn((self.model.config.horizon, ACTION_DIM), generator=gen)
        return np.asarray(r.poses, np.float32), actor, obj, verb_embedding(r.verb), noise

    def _sample(self, inputs: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, torch.Tensor]]
                ) -> list[Answer]:
        t0 = time.perf_counter()
        t = lambda k: torch.as_tensor(np.stack([x[k] for x in inputs]), dtype=torch.float32,  # noqa: E731
                                      device=self.device)
        obs = Observation(t(0), t(1), t(2), t(3))
        out = self.model.sample(obs, noise=torch.stack([x[4] for x in inputs])).cpu().numpy()
        ms = (time.perf_counter() - t0) * 1000
        self.batch_sizes[len(inputs)] += 1
        return [Answer(ActionChunk.from_array(o), len(inputs), ms) for o in out]

    def answer(self, requests: list[ChunkRequest]) -> list[Answer | Exception]:
        """Chunks for the requests that can be answered, errors (RequestError, or what the model raised) for the
        rest. When the batch fails, each request is run alone, so one bad request fails alone."""
        results: list[Answer | Exception] = []
        ready = []
        for k, r in enumerate(requests):
            try:
                ready.append((k, self._inputs(r)))
                results.append(RequestError("not computed"))
            except Exception as e:  # a request's own failure (bad values, missing mesh, alignment error)
                results.append(e)
        if not ready:
            return results
        try:
            for (k, _), chunk in zip(ready, self._sample([x for _, x in ready]), strict=True):
                results[k] = chunk
        except Exception:
            for k, x in ready:
                try:
                    results[k] = self._sample([x])[0]
                except Exception as e:
                    results[k] = e
        return results
