"""The aligner service over a real socket with a real Redis: caching, previews, limits, bad input, Redis down."""

from __future__ import annotations

import io
import json
import os
import socket
import uuid
from collections.abc import Iterator

import httpx
import numpy as np
import pytest
import schemathesis
from scipy.spatial.transform import Rotation

from funcanon.objects import make_object
from services.aligner.app import create_app
from services.aligner.settings import AlignerSettings
from services.common.cache import ByteStore
from tests.servers import assert_no_server_errors, serve

REDIS_URL = os.environ.get("REDIS_URL", "redis://127.0.0.1:6379/0")
FIELDS = {"action": "grasp", "role": "passive", "category": "mug"}


def mesh_file(category: str = "mug", seed: int = 3) -> bytes:
    buf = io.BytesIO()
    make_object(category, seed).mesh.export(buf, file_type="obj")
    return buf.getvalue()


@pytest.fixture(scope="module")
def store() -> ByteStore:
    s = ByteStore(REDIS_URL, prefix=f"funcanon-test-{uuid.uuid4().hex[:8]}")
    assert s.ping(), f"the tests need Redis at {REDIS_URL} (make test starts one)"
    return s


@pytest.fixture(scope="module")
def url(store: ByteStore) -> Iterator[str]:
    with serve(create_app(AlignerSettings(max_upload_mb=1.0), store)) as base:
        yield base


def post_align(url: str, data: bytes, name: str = "mug.obj", **fields: str) -> httpx.Response:
    return httpx.post(url + "/align", data={**FIELDS, **fields}, files={"file": (name, data)}, timeout=60)


def test_a_stored_mesh_is_given_back_by_its_key(url: str) -> None:
    data = mesh_file(seed=12)
    key = post_align(url, data).json()["mesh_sha256"]
    r = httpx.get(f"{url}/meshes/{key}", timeout=10)
    assert r.status_code == 200 and r.content == data and r.headers["x-mesh-format"] == "obj"
    r = httpx.get(f"{url}/meshes/{'0' * 64}", timeout=10)
    assert r.status_code == 404 and "no mesh stored" in r.json()["detail"]
    r = httpx.get(f"{url}/meshes/mug", timeout=10)
    assert r.status_code == 422 and "not a mesh key" in r.json()["detail"]


def test_align_then_cached(url: str, store: ByteStore) -> None:
    data = mesh_file(seed=11)
    first = post_align(url, data)
    assert first.status_code == 200, first.text
    body = first.json()
    for k in ("mesh_sha256", "action", "role", "regions", "functional_point", "yaw", "symmetric", "frame"):
        assert k in body
    assert body["part"] == "handle" and body["regions"][0].keys() >= {"id", "n_points", "centroid", "functional"}
    assert body["found"] is True and body["fallback"] is None and 0.5 <= body["confidence"] <= 1.0
    assert all(g["reason"] for g in body["regions"] if not g["functional"])  # each rejection says why
    assert store.get(f"align:{body['key']}") is not None  # cached in Redis under the key it returned
    second = post_align(url, data)
    assert second.json() == body
    metrics = httpx.get(url + "/metrics").text
    assert 'funcanon_align_cache_total{result="hit"}' in metrics


def test_mesh_key_and_pair(url: str) -> None:
    a = post_align(url, mesh_file(seed=1)).json()
    r = httpx.post(url + "/align", data={**FIELDS, "mesh_key": a["mesh_sha256"]}, timeout=60)
    assert r.status_code == 200 and r.json()["functional_point"] == a["functional_point"]
    r = httpx.post(url + "/align", data={**FIELDS, "mesh_key": "0" * 64}, timeout=60)
    assert r.status_code == 404 and "0" * 64 in r.json()["detail"]
    pair = httpx.post(url + "/align/pair", data=FIELDS, timeout=60,
                      files={"source": ("a.obj", mesh_file(seed=1)), "target": ("b.obj", mesh_file(seed=2))})
    assert pair.status_code == 200
    p = pair.json()
    assert abs(p["alignment_yaw"] - ((p["target"]["yaw"] - p["source"]["yaw"] + 3.14159265) % 6.2831853 - 3.14159265)) \
        < 1e-4


def test_preview_png(url: str) -> None:
    body = post_align(url, mesh_file(seed=12)).json()
    r = httpx.get(url + body["preview_url"], timeout=60)
    assert r.status_code == 200 and r.headers["content-type"] == "image/png" and r.content[:4] == b"\x89PNG"
    assert httpx.get(url + "/align/deadbeef/preview.png").status_code == 404


@pytest.mark.parametrize(("data", "name", "fields", "reason"), [
    (b"this is not a mesh\n", "bad.obj", {}, "no mesh geometry"),
    (b"v 0 0 0\n", "x.dae", {}, "unsupported mesh format"),
    (None, "mug.obj", {"action": "fly"}, "no object region serves"),
    (None, "mug.obj", {"role": "sideways"}, "unknown role"),
    (None, "mug.obj", {"up": "x"}, "unknown up axis"),
])
def test_bad_input_is_422(url: str, data: bytes | None, name: str, fields: dict[str, str], reason: str) -> None:
    r = post_align(url, data if data is not None else mesh_file(), name, **fields)
    assert r.status_code == 422 and reason in r.json()["detail"]


def test_a_part_that_is_not_there_is_answered_as_not_found(url: str) -> None:
    """A cup has no spout to water from: 200 with found false, no part and confidence 0 (the footprint's frame), so
    that a caller refuses rather than acts on a guess."""
    r = post_align(url, mesh_file("cup", 2), action="water", role="active", category="cup")
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["found"] is False and body["part"] is None and body["confidence"] == 0.0
    assert body["fallback"] == "footprint" and all(g["reason"] for g in body["regions"])


def test_a_y_up_file_is_aligned_with_up_y(url: str) -> None:
    """The same mug written Y-up and aligned with up=y: the same handle, its point in the file's own axes."""
    mesh = make_object("mug", 3).mesh.copy()
    z_up = post_align(url, mesh_file()).json()
    to_y = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]])  # z -> y
    buf = io.BytesIO()
    mesh.apply_transform(to_y).export(buf, file_type="obj")
    y_up = post_align(url, buf.getvalue(), up="y").json()
    assert y_up["part"] == "handle" and y_up["up"] == "y"
    expect = to_y[:3, :3] @ np.array(z_up["functional_point"])
    assert np.linalg.norm(np.array(y_up["functional_point"]) - expect) < 0.005


def test_no_mesh_at_all_is_422(url: str) -> None:
    r = httpx.post(url + "/align", data=FIELDS)
    assert r.status_code == 422 and "file" in r.json()["detail"]


def test_oversized_upload_is_refused_before_it_is_read(url: str) -> None:
    r = post_align(url, b"0" * 2_000_000)
    assert r.status_code == 413 and "limit of 1 MB" in r.json()["detail"]


def test_oversized_chunked_upload_is_refused_while_streaming(url: str) -> None:
    """No Content-Length: the limit is applied as the chunks arrive, on a raw socket."""
    host, port = url.removeprefix("http://").split(":")
    boundary = "b0undary"
    head = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"big.obj\"\r\n\r\n").encode()
    with socket.create_connection((host, int(port)), timeout=10) as sock:
        sock.sendall((f"POST /align HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: chunked\r\n"
                      f"Content-Type: multipart/form-data; boundary={boundary}\r\n\r\n").encode())
        chunk = head + b"v 0 0 0\n" * 40_000
        reply = b""
        try:
            for _ in range(10):
                sock.sendall(f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n")
                chunk = b"v 0 0 0\n" * 40_000
        except (BrokenPipeError, ConnectionResetError):
            pass
        sock.settimeout(10)
        try:
            while b"\r\n\r\n" not in reply:
                part = sock.recv(4096)
                if not part:
                    break
                reply += part
        except (ConnectionResetError, TimeoutError):
            pass
    assert reply.startswith(b"HTTP/1.1 413"), reply[:200]


def test_redis_down_still_answers_and_readyz_says_degraded() -> None:
    down = ByteStore("redis://127.0.0.1:1/0", timeout_s=0.05)
    with serve(create_app(AlignerSettings(), down)) as base:
        r = httpx.get(base + "/readyz")
        assert r.status_code == 200 and r.json() == {"status": "degraded", "checks": {"redis": False}}
        assert post_align(base, mesh_file(seed=2)).status_code == 200
        r = httpx.post(base + "/align", data={**FIELDS, "mesh_key": "ab" * 32}, timeout=30)
        assert r.status_code == 503 and "Redis" in r.json()["detail"]  # not a 404: the store could not be asked


def test_a_key_protects_align(store: ByteStore) -> None:
    from pydantic import SecretStr

    with serve(create_app(AlignerSettings(client_key=SecretStr("k"), auth="on"), store)) as base:
        assert post_align(base, mesh_file()).status_code == 401
        r = httpx.post(base + "/align", data=FIELDS, files={"file": ("m.obj", mesh_file())},
                       headers={"X-API-Key": "k"}, timeout=60)
        assert r.status_code == 200


@pytest.mark.parametrize("mode", list(schemathesis.GenerationMode), ids=lambda m: m.value)
def test_no_input_gives_a_server_error(url: str, mode: schemathesis.GenerationMode) -> None:
    assert_no_server_errors(url, mode, max_examples=25)


def _handle(seed: int) -> np.ndarray:
    mug = make_object("mug", seed)
    return mug.mesh.triangles_center[mug.labels == "handle"].mean(axis=0)


def _transfer_body(keys: tuple[str, str], actor_poses: list[dict[str, list[float]]], **extra: object
                   ) -> dict[str, object]:
    body: dict[str, object] = {
        "verb": "grasp", "actor_poses": actor_poses,
        "object_pose": {"position": [0.0, 0.0, 0.0], "quat_xyzw": [0.0, 0.0, 0.0, 1.0]},
        "target_object_pose": {"position": [0.3, -0.1, 0.0], "quat_xyzw": [0.0, 0.0, 0.8414710, 0.5403023]},
        "source_object_key": keys[0], "target_object_key": keys[1],
        "source_object_category": "mug", "target_object_category": "mug"}
    body.update(extra)
    return body


def test_transfer_carries_a_grasp_to_another_mug(url: str) -> None:
    keys = (post_align(url, mesh_file(seed=1)).json()["mesh_sha256"],
            post_align(url, mesh_file(seed=2)).json()["mesh_sha256"])
    down = Rotation.from_euler("x", np.pi).as_quat().tolist()
    src = _handle(1)
    poses = [{"position": (src + np.array([0, 0, 0.1 - 0.02 * k])).tolist(), "quat_xyzw": down} for k in range(6)]
    r = httpx.post(url + "/transfer", json=_transfer_body(keys, poses), timeout=60)
    assert r.status_code == 200, r.text
    out = r.json()
    assert len(out["actor_poses"]) == 6 and len(out["relative_poses"]) == 6
    target = Rotation.from_quat([0.0, 0.0, 0.8414710, 0.5403023]).apply(_handle(2)) + np.array([0.3, -0.1, 0.0])
    end = np.array(out["actor_poses"][-1]["position"])
    assert np.linalg.norm(end - target) < 0.015  # onto the other mug's handle, wherever it stands
    # raw frames only follow the mesh's own frame, and the translation form only the functional points
    raw = httpx.post(url + "/transfer", json=_transfer_body(keys, poses, frames="raw"), timeout=60).json()
    assert np.linalg.norm(np.array(raw["actor_poses"][-1]["position"]) - target) > 0.02
    moved = httpx.post(url + "/transfer", json=_transfer_body(keys, poses, form="translation"), timeout=60).json()
    assert moved["actor_poses"][0]["quat_xyzw"] == pytest.approx(down, abs=1e-6)


@pytest.mark.parametrize(("change", "status", "needle"), [
    ({"verb": "juggle"}, 422, "unknown verb"), ({"frames": "magic"}, 422, "unknown frames"),
    ({"target_object_key": "f" * 64}, 404, "f" * 64), ({"source_actor_key": "a" * 64}, 422, "both actor keys"),
    ({"actor_poses": []}, 422, "actor_poses"),
])
def test_transfer_bad_input(url: str, change: dict[str, object], status: int, needle: str) -> None:
    key = post_align(url, mesh_file(seed=1)).json()["mesh_sha256"]
    poses = [{"position": [0.0, 0.0, 0.2], "quat_xyzw": [0.0, 0.0, 0.0, 1.0]}]
    r = httpx.post(url + "/transfer", json={**_transfer_body((key, key), poses), **change}, timeout=60)
    assert r.status_code == status and needle in r.text


def test_transfer_refuses_nan(url: str) -> None:
    key = post_align(url, mesh_file(seed=1)).json()["mesh_sha256"]
    body = json.dumps(_transfer_body((key, key), [{"position": [0.0, 0.0, 0.2], "quat_xyzw": [0.0, 0.0, 0.0, 1.0]}]))
    body = body.replace("0.2]", "NaN]")
    r = httpx.post(url + "/transfer", content=body, headers={"content-type": "application/json"}, timeout=60)
    assert r.status_code == 422 and "finite" in r.text
