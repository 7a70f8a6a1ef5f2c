"""The aligner's results shared through Redis (services.common.aligned): a policy worker's cloud for a mesh the
aligner aligned is made from the aligner's frame and surface sample, the same as aligning it again, without
aligning; a mesh it has not aligned is aligned where it is needed."""

from __future__ import annotations

import io
import os
import uuid

import httpx
import numpy as np
import pytest

from funcanon.objects import load_mesh, make_object
from funcanon.policy.inference import CloudCache, MeshRegistry, RequestError
from funcanon.policy.perception import perceive
from services.aligner.app import create_app
from services.aligner.settings import AlignerSettings
from services.common.aligned import AlignedFrames
from services.common.cache import ByteStore
from tests.servers import serve


def _kettle() -> bytes:
    buf = io.BytesIO()
    make_object("kettle", 2).mesh.export(buf, file_type="obj")
    return buf.getvalue()


@pytest.fixture
def store() -> ByteStore:
    s = ByteStore(os.environ.get("REDIS_URL", "redis://127.0.0.1:6379/0"),
                  prefix=f"funcanon-test-{uuid.uuid4().hex[:8]}")
    assert s.ping(), "the tests need Redis (make test starts one)"
    return s


def test_a_worker_takes_the_aligners_alignment_and_does_not_align_again(store: ByteStore) -> None:
    data = _kettle()
    with serve(create_app(AlignerSettings(), store)) as aligner:
        r = httpx.post(f"{aligner}/align", data={"action": "pour", "role": "active", "category": "kettle"},
                       files={"file": ("kettle.obj", data)}, timeout=120)
        assert r.status_code == 200, r.text
    key = r.json()["mesh_sha256"]
    cache = CloudCache(MeshRegistry(), "functional", 128, aligned=AlignedFrames(store))  # no mesh to align here
    cloud = cache.cloud(key, "kettle", "pour", "active")
    expected = perceive(load_mesh(data, "obj"), "kettle", "pour", "active", "functional", 128).cloud
    assert cache.aligned_here == 0 and cloud.shape == (128, 4) and cloud[:, 3].any()
    assert np.allclose(cloud, expected, atol=1e-6)
    with pytest.raises(RequestError, match="no mesh stored"):  # a (verb, role) the aligner has not aligned
        cache.cloud(key, "kettle", "grasp", "passive")


def test_a_mesh_the_aligner_has_not_aligned_is_aligned_where_it_is_needed(store: ByteStore) -> None:
    registry = MeshRegistry()
    key = registry.add(load_mesh(_kettle(), "obj"))
    cache = CloudCache(registry, "functional", 64, aligned=AlignedFrames(store))
    assert cache.cloud(key, "kettle", "grasp", "passive").shape == (64, 4) and cache.aligned_here == 1
