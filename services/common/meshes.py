"""Meshes in the shared byte store under the SHA-256 of their file: the aligner puts them there, the policy
service reads them by key, so requests carry keys and not meshes."""

from __future__ import annotations

from collections import OrderedDict

from funcanon.objects.mesh_io import DEFAULT_MAX_FACES, NormalizedMesh, load_mesh, mesh_key
from services.common.cache import ByteStore


class MeshStore:
    """`mesh:{sha}` holds the file's bytes and `mesh:{sha}:format` its format; loaded meshes are kept (LRU)."""

    def __init__(self, store: ByteStore, ttl_s: int | None = None, max_faces: int = DEFAULT_MAX_FACES,
                 items: int = 32) -> None:
        self.store, self.ttl_s, self.max_faces, self.items = store, ttl_s, max_faces, items
        self.loaded: OrderedDict[str, NormalizedMesh] = OrderedDict()

    def add(self, data: bytes, fmt: str) -> str:
        """Store a mesh file under its SHA-256; returns the key."""
        sha = mesh_key(data)
        self.put(sha, data, fmt)
        return sha

    def put(self, sha: str, data: bytes, fmt: str) -> None:
        self.store.set(f"mesh:{sha}", data, self.ttl_s)
        self.store.set(f"mesh:{sha}:format", fmt.encode(), self.ttl_s)

    def raw(self, sha: str) -> tuple[bytes, str] | None:
        data, fmt = self.store.get(f"mesh:{sha}"), self.store.get(f"mesh:{sha}:format")
        return None if data is None or fmt is None else (data, fmt.decode())

    def mesh(self, sha: str) -> NormalizedMesh | None:
        """The stored mesh, loaded and normalised (MeshError if the stored file is not a usable mesh)."""
        if sha in self.loaded:
            self.loaded.move_to_end(sha)
            return self.loaded[sha]
        raw = self.raw(sha)
        if raw is None:
            return None
        mesh = load_mesh(raw[0], raw[1], max_faces=self.max_faces)
        mesh.sha256 = sha
        self.loaded[sha] = mesh
        while len(self.loaded) > self.items:
            self.loaded.popitem(last=False)
        return mesh
