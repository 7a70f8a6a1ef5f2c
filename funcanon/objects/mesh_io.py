"""Mesh loading and normalisation (DESIGN.md): footprint centred, base at z = 0, up axis z, in metres.

The transform back to the input file's coordinates is kept, so results can be reported there.
"""

from __future__ import annotations

import hashlib
import io
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np
import trimesh

FORMATS = ("obj", "stl", "ply", "glb", "gltf", "off")
DEFAULT_MAX_FACES = 500_000
MESH_KEY = re.compile(r"^[0-9a-f]{64}$")  # a mesh's key in the services: the SHA-256 of its file (mesh_key)


def mesh_key(data: bytes) -> str:
    """The key a mesh file is known by in the services and caches: the SHA-256 of its bytes."""
    return hashlib.sha256(data).hexdigest()


class MeshError(ValueError):
    """The input is not a usable mesh; the message says why in one line."""


@dataclass
class NormalizedMesh:
    """A mesh in the normalised object frame and the way back to the input coordinates."""

    mesh: trimesh.Trimesh
    to_input: np.ndarray  # 4x4: normalised frame -> input file coordinates
    sha256: str
    name: str = "mesh"

    def points_to_input(self, points: np.ndarray) -> np.ndarray:
        return trimesh.transform_points(np.asarray(points, dtype=float).reshape(-1, 3), self.to_input)

    def in_input(self) -> trimesh.Trimesh:
        """The mesh in the input file's coordinates (the frame a user measures an object's pose in)."""
        return cast(trimesh.Trimesh, self.mesh.copy().apply_transform(self.to_input))


def mesh_sha256(mesh: trimesh.Trimesh) -> str:
    """A mesh's key when it has no file: the SHA-256 of its vertex and face arrays."""
    return hashlib.sha256(np.ascontiguousarray(mesh.vertices).tobytes()
                          + np.ascontiguousarray(mesh.faces).tobytes()).hexdigest()


def _as_trimesh(loaded: object) -> trimesh.Trimesh:
    if isinstance(loaded, trimesh.Scene):
        geoms = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh) and len(g.faces)]
        if not geoms:
            raise MeshError("the file holds a scene with no mesh geometry")
        return cast(trimesh.Trimesh, trimesh.util.concatenate(geoms))
    if isinstance(loaded, trimesh.Trimesh):
        return loaded
    raise MeshError(f"the file holds a {type(loaded).__name__}, not a triangle mesh")


def normalize(mesh: trimesh.Trimesh, sha256: str = "", name: str = "mesh",
              up: str = "z", max_faces: int = DEFAULT_MAX_FACES) -> NormalizedMesh:
    """Validate a mesh and move it to the normalised frame."""
    if len(mesh.faces) == 0:
        raise MeshError("the mesh has no faces")
    if len(mesh.faces) > max_faces:
        raise MeshError(f"the mesh has {len(mesh.faces)} faces; the limit is {max_faces}")
    if not np.all(np.isfinite(mesh.vertices)):
        raise MeshError("the mesh has NaN or infinite vertex coordinates")
    mesh = trimesh.Trimesh(mesh.vertices.copy(), mesh.faces.copy(), process=True)
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) == 0 or mesh.area <= 0:
        raise MeshError("the mesh is degenerate: all its faces have zero area")
    if float(np.min(mesh.extents)) <= 1e-6 * max(float(np.max(mesh.extents)), 1e-12) or mesh.extents.max() < 1e-5:
        raise MeshError(f"the mesh has zero size along an axis (extents {np.round(mesh.extents, 6).tolist()})")
    to_norm = np.eye(4)
    if up == "y":  # glTF's convention: +y up
        to_norm = trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])
    elif up != "z":
        raise MeshError(f"unknown up axis '{up}': use z or y")
    mesh.apply_transform(to_norm)
    lo, hi = mesh.bounds
    shift = trimesh.transformations.translation_matrix([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    mesh.apply_transform(shift)
    to_norm = shift @ to_norm
    return NormalizedMesh(mesh, np.linalg.inv(to_norm), sha256, name)


def declared_faces(data: bytes, file_type: str) -> int | None:
    """How many faces the file says it has, read without parsing it (at least that many: an OBJ's polygons
    become more triangles); None where the format does not say cheaply (glTF text)."""
    if file_type == "stl":
        if len(data) >= 84:
            n = int.from_bytes(data[80:84], "little")
            if 84 + 50 * n == len(data):  # binary STL: its count, checked against its size
                return n
        return data.count(b"facet ") if data.lstrip()[:5].lower() == b"solid" else None
    if file_type == "obj":
        return data.count(b"\nf ") + data.startswith(b"f ")
    if file_type == "ply":
        header = data[:data.find(b"end_header")] if b"end_header" in data[:65536] else b""
        m = re.search(rb"element\s+face\s+(\d+)", header)
        return int(m.group(1)) if m else None
    if file_type == "off":
        rows = [r.split(b"#")[0].split() for r in data[:4096].splitlines()]
        rows = [r for r in rows if r]
        counts = rows[0][3:] if rows and rows[0][0].upper().endswith(b"OFF") and len(rows[0]) > 3 else \
            (rows[1] if len(rows) > 1 else [])
        return int(counts[1]) if len(counts) > 1 and counts[1].isdigit() else None
    if file_type == "glb" and len(data) >= 20 and data[:4] == b"glTF" and data[16:20] == b"JSON":
        try:
            doc = json.loads(data[20:20 + int.from_bytes(data[12:16], "little")])
            accessors = doc.get("accessors", [])
            total = 0
            for mesh in doc.get("meshes", []):
                for prim in mesh.get("primitives", []):
                    if prim.get("mode", 4) != 4:
                        continue
                    index = prim.get("indices", prim.get("attributes", {}).get("POSITION"))
                    total += int(accessors[index]["count"]) // 3
            return total
        except (ValueError, KeyError, IndexError, TypeError, AttributeError):
            return None
    return None


def load_mesh(source: str | Path | bytes, file_type: str | None = None, max_faces: int = DEFAULT_MAX_FACES,
              up: str | None = None) -> NormalizedMesh:
    """Load OBJ, STL, PLY, GLB/GLTF or OFF from a path or bytes, validate it and normalise it.

    Raises MeshError for anything that is not a usable mesh. `up` defaults to y for glTF, z otherwise.
    """
    if isinstance(source, (str, Path)):
        path = Path(source)
        if not path.is_file():
            raise MeshError(f"no such file: {path}")
        data = path.read_bytes()
        name = path.name
        file_type = file_type or path.suffix.lstrip(".").lower()
    else:
        data, name = bytes(source), "upload"
    file_type = (file_type or "").lower()
    if file_type not in FORMATS:
        raise MeshError(f"unsupported mesh format '{file_type}': use one of {', '.join(FORMATS)}")
    if not data:
        raise MeshError("the file is empty")
    declared = declared_faces(data, file_type)
    if declared is not None and declared > max_faces:  # before the parse, which would take the memory
        raise MeshError(f"the mesh has {declared} faces; the limit is {max_faces}")
    try:
        loaded = trimesh.load(io.BytesIO(data), file_type=file_type, process=False)
    except Exception as e:  # trimesh raises many types for malformed files
        reason = str(e).splitlines()[0][:160] if str(e) else type(e).__name__
        raise MeshError(f"cannot read the file as {file_type.upper()}: {reason}") from None
    mesh = _as_trimesh(loaded)
    up = up or ("y" if file_type in ("glb", "gltf") else "z")
    return normalize(mesh, mesh_key(data), name, up=up, max_faces=max_faces)
