"""What the policy sees of an object for one step: its functional frame for (verb, role) and its cloud in that
frame with the functional mask, computed as the training data computed them. Aligned once per mesh and step."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from funcanon.objects.mesh_io import NormalizedMesh
from funcanon.transfer import Frame, object_frame, surface_cloud


def _box(lo: tuple[float, float, float], hi: tuple[float, float, float], n: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.uniform(lo, hi, size=(n, 3))


# the Panda's hand in its TCP frame (z is the approach direction): two fingers (the functional part) and the palm
GRIPPER_CLOUD = np.vstack([
    np.c_[_box((-0.01, 0.035, -0.045), (0.01, 0.045, 0.0), 96), np.ones(96)],
    np.c_[_box((-0.01, -0.045, -0.045), (0.01, -0.035, 0.0), 96), np.ones(96)],
    np.c_[_box((-0.03, -0.1, -0.1), (0.03, 0.1, -0.045), 256), np.zeros(256)],
]).astype(np.float32)


def gripper_cloud(n: int) -> np.ndarray:
    """(n, 4): a fixed subsample of the hand's cloud, in the TCP frame."""
    return GRIPPER_CLOUD[np.random.default_rng(0).permutation(len(GRIPPER_CLOUD))[:n]]


def cloud_in_frame(points: np.ndarray, frame: np.ndarray, mask: np.ndarray, n: int) -> np.ndarray:
    """(n, 4): points (body frame) in the functional frame, with the mask; a fixed subsample."""
    local = (np.linalg.inv(frame) @ np.c_[points, np.ones(len(points))].T).T[:, :3]
    pick = np.random.default_rng(0).permutation(len(points))[:n]
    return np.c_[local[pick], mask[pick]].astype(np.float32)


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
