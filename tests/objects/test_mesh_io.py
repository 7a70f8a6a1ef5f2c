"""Mesh loading and normalisation: every format, the way back to the input, and clear errors."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
import trimesh

from funcanon.objects import FORMATS, MeshError, load_mesh, make_object
from funcanon.objects.mesh_io import declared_faces

YCB = Path(__file__).resolve().parents[2].parent / "shared" / "meshes" / "ycb"


def _bytes(mesh: trimesh.Trimesh, fmt: str) -> bytes:
    buf = io.BytesIO()
    mesh.export(buf, file_type=fmt)
    return buf.getvalue()


@pytest.mark.parametrize("fmt", [f for f in FORMATS if f != "gltf"])
def test_every_format_loads_and_normalises(fmt: str) -> None:
    m = trimesh.creation.box(extents=[0.1, 0.2, 0.3])
    m.apply_translation([1.0, 2.0, 3.0])
    nm = load_mesh(_bytes(m, fmt), fmt)
    lo, hi = nm.mesh.bounds
    assert np.allclose([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]], 0, atol=1e-6)
    assert np.allclose(nm.mesh.extents, [0.1, 0.2, 0.3], atol=1e-6) or fmt == "glb"
    back = nm.points_to_input(nm.mesh.vertices)
    assert np.allclose(back.min(axis=0), m.bounds[0], atol=1e-6) or fmt == "glb"
    assert len(nm.sha256) == 64


def test_gltf_is_y_up() -> None:
    m = trimesh.creation.box(extents=[0.1, 0.3, 0.2])  # tall along y, as glTF would store an upright object
    nm = load_mesh(_bytes(m, "glb"), "glb")
    assert np.allclose(nm.mesh.extents, [0.1, 0.2, 0.3], atol=1e-6)


def test_procedural_object_round_trip(tmp_path: Path) -> None:
    obj = make_object("mug", 3)
    obj.save(tmp_path / "mug.obj")
    nm = load_mesh(tmp_path / "mug.obj")
    assert len(nm.mesh.faces) == len(obj.mesh.faces)
    assert (tmp_path / "mug.obj.parts.json").is_file()


@pytest.mark.parametrize(
    ("data", "fmt", "reason"),
    [
        (b"this is not a mesh\n", "obj", "no mesh geometry"),
        (b"", "obj", "empty"),
        (b"solid x\nendsolid x\n", "stl", None),
        (b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", "obj", "degenerate"),
        (b"v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "obj", "NaN"),
        (b"v inf 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "obj", "NaN or infinite"),
        (b"v 0 0 0\nv 1 0 0\n", "obj", "not a triangle mesh"),
        (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "obj", "zero size"),
        (b"OFF\n3 1 0\n0 0 0\n1 0 0\n", "off", None),
        (b"\x00\x01garbage", "ply", None),
        (b"{}", "gltf", None),
        (b"v 0 0 0\n", "dae", "unsupported mesh format"),
    ],
)
def test_bad_input_is_a_mesh_error(data: bytes, fmt: str, reason: str | None) -> None:
    with pytest.raises(MeshError, match=reason):
        load_mesh(data, fmt)


def test_face_limit() -> None:
    data = _bytes(trimesh.creation.icosphere(subdivisions=3), "stl")
    with pytest.raises(MeshError, match="limit is 100"):
        load_mesh(data, "stl", max_faces=100)


@pytest.mark.parametrize("fmt", [*[f for f in FORMATS if f != "gltf"], "stl_ascii"])
def test_the_face_count_is_read_without_parsing_and_the_limit_checked_before_the_parse(
        fmt: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """A file with too many faces is refused before trimesh reads it (a 2M-face mesh would take hundreds of MB
    first)."""
    sphere = trimesh.creation.icosphere(subdivisions=3)  # 1,280 faces
    data = sphere.export(file_type="stl_ascii").encode() if fmt == "stl_ascii" else _bytes(sphere, fmt)
    fmt = fmt.removesuffix("_ascii")
    assert declared_faces(data, fmt) == len(sphere.faces)

    def no_parse(*_: object, **__: object) -> None:
        raise AssertionError("parsed")

    monkeypatch.setattr(trimesh, "load", no_parse)
    with pytest.raises(MeshError, match="1280 faces; the limit is 1000"):
        load_mesh(data, fmt, max_faces=1000)


def test_missing_file() -> None:
    with pytest.raises(MeshError, match="no such file"):
        load_mesh("/nonexistent/mesh.obj")


@pytest.mark.skipif(not YCB.is_dir(), reason="../shared/meshes/ycb is not here")
def test_real_ycb_meshes_load() -> None:
    for path in sorted(YCB.glob("*/textured*.obj")):
        nm = load_mesh(path)
        assert nm.mesh.bounds[0][2] == pytest.approx(0.0, abs=1e-9) and len(nm.mesh.faces) > 1000
