"""Functional alignment (the paper's component B): mesh -> regions -> functional frame -> alignment yaw."""

from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from funcanon.align.choice import SINGLE_PARTS, body_radius, off_body
from funcanon.align.features import EXTRACTORS, FeatureError, make_extractor
from funcanon.align.frame import alignment_yaw, frame_for, geometric_frame, oriented
from funcanon.align.parts import ASYMMETRIC_PARTS, RoleError, part_masks
from funcanon.align.recognition import CLASSIFIERS, Recognition, VLMSettings, recognise_rules, recognise_vlm
from funcanon.align.regions import DEFAULT_REGIONS, propose_regions
from funcanon.align.surface import Surface, analyse, usable
from funcanon.geometry import pose_matrix
from funcanon.objects.mesh_io import MeshError, NormalizedMesh, load_mesh, mesh_sha256, normalize
from funcanon.schemas import FunctionalFrame, Pose, Region

ALGORITHM_VERSION = "align-6"
MODES = ("functional", "geom-only")
FOOTPRINT = "footprint"  # the fallback frame where no part serves: the centroid and the footprint's major axis

__all__ = ["ALGORITHM_VERSION", "CLASSIFIERS", "EXTRACTORS", "MODES", "AlignError", "Alignment", "align",
           "align_detailed", "align_pair"]


class AlignError(ValueError):
    """Alignment cannot be done for this input; the message says why in one line."""


@dataclass
class Alignment:
    """The frame and what it was computed from (normalised frame), for previews and benchmarks."""

    frame: FunctionalFrame
    mesh: NormalizedMesh
    surface: Surface
    regions: np.ndarray  # (N,) region id per surface point
    accepted: np.ndarray  # (N,) bool
    point_norm: np.ndarray  # v_o in the normalised frame
    yaw_norm: float
    timings: dict[str, float]


MeshInput = NormalizedMesh | trimesh.Trimesh | str | Path

_ANALYSES: OrderedDict[tuple[str, str, int, int, int], tuple[Surface, np.ndarray, dict[str, float]]] = OrderedDict()


def as_normalized(mesh: MeshInput, up: str | None = None) -> NormalizedMesh:
    """The mesh in the normalised frame; `up` ("z" or "y") is the input's up axis (a NormalizedMesh has one)."""
    if isinstance(mesh, NormalizedMesh):
        return mesh
    if isinstance(mesh, trimesh.Trimesh):
        return normalize(mesh, mesh_sha256(mesh), up=up or "z")
    return load_mesh(mesh, up=up)


def _analysis(nm: NormalizedMesh, features: str, n_points: int, n_regions: int, seed: int
              ) -> tuple[Surface, np.ndarray, dict[str, float]]:
    """Surface cues and regions, computed once per (mesh, extractor, sizes) in this process."""
    key = (nm.sha256, features, n_points, n_regions, seed)
    if key in _ANALYSES:
        _ANALYSES.move_to_end(key)
        return _ANALYSES[key]
    t0 = time.perf_counter()
    surface = analyse(nm.mesh, n_points=n_points, seed=seed)
    t1 = time.perf_counter()
    feats = make_extractor(features)(surface)
    t2 = time.perf_counter()
    regions = propose_regions(feats, n_regions, seed)
    t3 = time.perf_counter()
    timings = {"render_and_cues_s": t1 - t0, "features_s": t2 - t1, "clustering_s": t3 - t2}
    _ANALYSES[key] = (surface, regions, timings)
    while len(_ANALYSES) > 16:
        _ANALYSES.popitem(last=False)
    return surface, regions, timings


def align_detailed(mesh: MeshInput, action: str, role: str, category: str | None = None,
                   features: str = "geometric", classifier: str = "rules", mode: str = "functional",
                   n_points: int = 3000, n_regions: int = DEFAULT_REGIONS, seed: int = 0,
                   vlm_settings: VLMSettings | None = None, up: str | None = None) -> Alignment:
    """`align`, keeping the intermediate results."""
    if mode not in MODES:
        raise AlignError(f"unknown mode '{mode}': choose one of {', '.join(MODES)}")
    if classifier not in CLASSIFIERS:
        raise AlignError(f"unknown classifier '{classifier}': choose one of {', '.join(CLASSIFIERS)}")
    if role not in ("active", "passive"):
        raise AlignError(f"unknown role '{role}': choose active or passive")
    try:
        nm = as_normalized(mesh, up)
        surface, regions, timings = _analysis(nm, features, n_points, n_regions, seed)
        usable(surface)
    except (MeshError, FeatureError) as e:
        raise AlignError(str(e)) from None
    timings = dict(timings)
    t0 = time.perf_counter()
    body_r = body_radius(surface)
    masks: dict[str, np.ndarray] = {}
    try:
        if mode == "geom-only":
            rec = Recognition(np.zeros(len(surface.points), dtype=bool), None, {}, fallback=FOOTPRINT)
        else:
            masks = part_masks(surface)
            if classifier == "rules":
                rec = recognise_rules(surface, regions, masks, action, role)
            else:
                rec = recognise_vlm(surface, regions, action, role, category, vlm_settings)
    except RoleError as e:
        raise AlignError(str(e)) from None
    accepted = rec.mask
    confidence = rec.confidence
    if not rec.found:  # geom-only, or nothing serves: the footprint's frame, reported as no part found
        fr = geometric_frame(surface.points, surface.axis_xy)
        rec.fallback = FOOTPRINT
    else:
        asym = {p: surface.points[masks[p]] for p in ASYMMETRIC_PARTS if p != rec.part}
        served = rec.part if rec.part is not None else _mostly(masks, accepted)
        if rec.point is not None:
            fr = oriented(rec.point, surface.axis_xy, body_r, asym)
        else:
            fr = frame_for(f"{action}/{role}", surface.points, surface.normals, surface.covered, accepted,
                           surface.axis_xy, body_r, asym, served)
        if served in SINGLE_PARTS and not off_body(fr.point, surface, body_r):
            confidence = 0.0  # a piece that sticks out has its point inside the body: not to be trusted
    timings["recognition_s"] = time.perf_counter() - t0

    to_in = nm.to_input
    pose_in = to_in @ pose_matrix(fr.point, fr.yaw)
    axis_in = to_in[:3, :3] @ np.array([np.cos(fr.yaw), np.sin(fr.yaw), 0.0])
    up_in = to_in[:3, :3] @ np.array([0.0, 0.0, 1.0])
    yaw_in = fr.yaw if np.allclose(up_in, [0, 0, 1], atol=1e-6) else float(np.arctan2(axis_in[1], axis_in[0]))
    region_list = []
    for m in np.unique(regions):
        sel = regions == m
        c = nm.points_to_input(surface.points[sel].mean(axis=0))[0]
        region_list.append(Region(id=int(m), n_points=int(sel.sum()), centroid=_r(c),
                                  functional=bool(accepted[sel].any()), part=rec.region_parts.get(int(m)),
                                  reason=rec.reasons.get(int(m))))
    frame = FunctionalFrame(
        mesh_sha256=nm.sha256, action=action, role=role, category=category, mode=mode, features=features,
        classifier=classifier, part=rec.part, found=rec.found, confidence=round(float(confidence), 3),
        fallback=rec.fallback, regions=region_list,
        functional_point=_r(nm.points_to_input(fr.point)[0]), yaw=round(yaw_in, 6), symmetric=fr.symmetric,
        heading_from=fr.heading_from,
        pose=Pose(position=_r(pose_in[:3, 3]),
                   quat_xyzw=[round(float(q), 6) for q in Rotation.from_matrix(pose_in[:3, :3]).as_quat()]),
    )
    return Alignment(frame, nm, surface, regions, accepted, fr.point, fr.yaw, timings)


def _mostly(masks: dict[str, np.ndarray], accepted: np.ndarray) -> str | None:
    """The part that most of the accepted points show (the VLM names no part), if one does."""
    shares = {p: float(m[accepted].mean()) for p, m in masks.items()}
    best = max(shares, key=lambda p: shares[p], default=None)
    return best if best is not None and shares[best] >= 0.5 else None


def _r(v: Any) -> list[float]:
    return [round(float(x), 6) for x in v]


def align(mesh: MeshInput, action: str, role: str, category: str | None = None, **kwargs: Any) -> FunctionalFrame:
    """The functional frame of `mesh` for (action, role), in the input file's coordinates.

    kwargs: features ("geometric" | "dinov2"), classifier ("rules" | "vlm"), mode ("functional" | "geom-only"),
    n_points, n_regions, seed, vlm_settings, up ("z" | "y": the input's up axis; default z, y for glTF). Raises
    AlignError with a one-line reason when the mesh cannot be used; where no part serves (action, role) the frame
    says so (`found` false, the footprint's frame) rather than guessing one.
    """
    return align_detailed(mesh, action, role, category, **kwargs).frame


def align_pair(src: MeshInput, tgt: MeshInput, action: str, role: str, **kwargs: Any) -> float:
    """The yaw (rad) about z that carries src's functional vector onto tgt's."""
    a = align(src, action, role, **kwargs)
    b = align(tgt, action, role, **kwargs)
    return alignment_yaw(a.yaw, b.yaw)
