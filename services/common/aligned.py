"""The aligner's results in the shared byte store, by the names both services use: each alignment's frame as JSON
under `align:{key}` and its surface sample (the mesh's coordinates, with the functional mask) under
`align:{key}:cloud`, `key` naming the mesh, the parameters and the algorithm's version. The aligner writes them; a
policy worker reads them (`AlignedFrames`) instead of aligning the mesh again."""

from __future__ import annotations

import hashlib
import io
import json
from typing import Any

import numpy as np

from funcanon.align import ALGORITHM_VERSION
from funcanon.geometry import matrix
from services.common.cache import ByteStore

# POST /align's defaults, the gateway's requests
DEFAULTS = {"features": "geometric", "classifier": "rules", "mode": "functional", "up": None}


def result_key(mesh_sha: str, params: dict[str, Any]) -> str:
    """The cache key of one alignment: mesh, parameters, algorithm version."""
    text = "|".join([ALGORITHM_VERSION, mesh_sha, *(f"{k}={params[k]}" for k in sorted(params))])
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def pack_surface(points: np.ndarray, mask: np.ndarray) -> bytes:
    """(N, 3) points and (N,) mask as one .npy of (N, 4) float64."""
    buf = io.BytesIO()
    np.save(buf, np.c_[np.asarray(points, float), np.asarray(mask, float)], allow_pickle=False)
    return buf.getvalue()


class AlignedFrames:
    """funcanon.policy.inference's AlignedSource over the aligner's store (its defaults' alignments)."""

    def __init__(self, store: ByteStore) -> None:
        self.store = store

    def surface(self, key: str, category: str | None, verb: str, role: str
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        name = result_key(key, {"action": verb, "role": role, "category": category or None, **DEFAULTS})
        frame, cloud = self.store.get(f"align:{name}"), self.store.get(f"align:{name}:cloud")
        if frame is None or cloud is None:
            return None
        pose = json.loads(frame)["frame"]
        surface = np.load(io.BytesIO(cloud), allow_pickle=False)
        return matrix(np.array(pose["position"]), np.array(pose["quat_xyzw"])), surface[:, :3], surface[:, 3] > 0.5
