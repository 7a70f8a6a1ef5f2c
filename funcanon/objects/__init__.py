"""Objects: mesh loading and normalisation, procedural families with part labels."""

from funcanon.objects.families import APPLIES, CATEGORIES, ProceduralObject, make_object
from funcanon.objects.mesh_io import FORMATS, MeshError, NormalizedMesh, load_mesh, mesh_sha256, normalize

__all__ = ["APPLIES", "CATEGORIES", "FORMATS", "MeshError", "NormalizedMesh", "ProceduralObject", "load_mesh",
           "make_object", "mesh_sha256", "normalize"]
