"""What the policy sees of an object for one step: its functional frame for (verb, role) and its cloud in that
frame with the functional mask, computed as the training data computed them. Aligned once per mesh and step."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from funcanon.objects.mesh_io import NormalizedMesh
from funcanon.policy.dataset import cloud_in_frame
from funcanon.transfer import Frame, object_frame, surface_cloud


@dataclass
class Perception:
    """The frame and cloud of one object for one (verb, role)."""

    frame: Frame
    cloud: np.ndarray  # (n, 4) in the frame, with the functional mask


def perceive(mesh: trimesh.Trimesh | NormalizedMesh, category: str | None, verb: str, role: str, variant: str,
             n_points: int) -> Perception:
    """Align a mesh (the aligner, on the fly) and sample its cloud in the frame."""
    frame = object_frame(mesh, category, verb, role, variant)
    points, mask = surface_cloud(mesh, category, verb, role, variant)
    return Perception(frame, cloud_in_frame(points, frame.matrix, mask, n_points))
