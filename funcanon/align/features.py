"""Per-point feature extractors for region proposal.

`geometric` (default, offline) stacks the surface cues. `dinov2` runs transformers' Dinov2Model on the
rendered views and lifts the per-pixel features onto the points (a point's feature is the mean over the views
that see it), as UAD does; the weights come from the local folder named by FUNCANON_DINOV2_PATH.
"""

from __future__ import annotations

import os
from functools import lru_cache
from typing import Any, Protocol

import numpy as np

from funcanon.align.render import project
from funcanon.align.surface import Surface

EXTRACTORS = ("geometric", "dinov2")


class FeatureError(RuntimeError):
    """An extractor cannot run (for dinov2: no local weights)."""


class Extractor(Protocol):
    name: str

    def __call__(self, s: Surface) -> np.ndarray: ...


def _position(s: Surface) -> np.ndarray:
    centred = s.points - np.array([s.axis_xy[0], s.axis_xy[1], 0.0])
    return centred / s.size


class GeometricExtractor:
    """Position, distance from the top and the bottom, normal, protrusion, facing the axis, enclosure,
    covered, visibility: one row per point."""

    name = "geometric"

    def __call__(self, s: Surface) -> np.ndarray:
        z = s.points[:, 2:3] / s.height
        from_top = (s.body_top - s.points[:, 2:3]) / s.height
        near_top = np.clip(1.0 - from_top / 0.15, 0.0, 1.0)  # 1 at the top edge, 0 below 15 % of the height
        near_bottom = np.clip(1.0 - z / 0.1, 0.0, 1.0)
        return np.hstack([
            3.0 * near_top,
            2.0 * near_bottom,
            2.0 * _position(s),
            0.6 * s.normals,
            3.0 * s.protrusion[:, None].astype(float),
            0.8 * np.clip(s.facing_axis, -1, 1)[:, None],
            1.0 * s.enclosed[:, None],
            0.5 * z,
            0.5 * s.covered[:, None].astype(float),
            0.5 * s.visible.mean(axis=1, keepdims=True),
        ])


@lru_cache(maxsize=2)
def load_dinov2(path: str) -> tuple[Any, Any]:
    """Dinov2Model and its image processor from a local folder (never a hub download)."""
    from transformers import AutoImageProcessor, Dinov2Model

    if not os.path.isdir(path):
        raise FeatureError(f"FUNCANON_DINOV2_PATH={path} is not a folder with DINOv2 weights")
    model = Dinov2Model.from_pretrained(path, local_files_only=True).eval()
    try:
        processor = AutoImageProcessor.from_pretrained(path, local_files_only=True)
    except OSError:
        processor = None
    return model, processor


class Dinov2Extractor:
    """DINOv2 patch features of every view, upsampled to pixels, lifted to the points, reduced by PCA."""

    name = "dinov2"

    def __init__(self, path: str | None = None, dims: int = 16) -> None:
        path = path or os.environ.get("FUNCANON_DINOV2_PATH")
        if not path:
            raise FeatureError("the dinov2 extractor needs FUNCANON_DINOV2_PATH (a local folder with the weights)")
        self.model, self.processor = load_dinov2(path)
        self.dims = dims

    def pixel_features(self, rgb: np.ndarray) -> np.ndarray:
        """(H, W, D) features for one view."""
        import torch
        import torch.nn.functional as F

        cfg = self.model.config
        side = int(getattr(cfg, "image_size", 224))
        side -= side % cfg.patch_size
        img = torch.from_numpy(rgb).float().permute(2, 0, 1)[None] / 255.0
        img = F.interpolate(img, size=(side, side), mode="bilinear", align_corners=False)
        mean = torch.tensor([0.485, 0.456, 0.406])[None, :, None, None]
        std = torch.tensor([0.229, 0.224, 0.225])[None, :, None, None]
        with torch.no_grad():
            out = self.model(pixel_values=(img - mean) / std).last_hidden_state[0, 1:]
        g = side // cfg.patch_size
        grid = out[: g * g].reshape(g, g, -1).permute(2, 0, 1)[None]
        h, w = rgb.shape[:2]
        return F.interpolate(grid, size=(h, w), mode="bilinear", align_corners=False)[0].permute(1, 2, 0).numpy()

    def __call__(self, s: Surface) -> np.ndarray:
        from sklearn.decomposition import PCA

        acc: np.ndarray | None = None
        count = np.zeros(len(s.points))
        for k, view in enumerate(s.views):
            feats = self.pixel_features(view.rgb)
            uv, _, _ = project(s.points, view)
            seen = s.visible[:, k]
            if acc is None:
                acc = np.zeros((len(s.points), feats.shape[-1]))
            acc[seen] += feats[uv[seen, 1], uv[seen, 0]]
            count += seen
        assert acc is not None
        lifted = np.where(count[:, None] > 0, acc / np.maximum(count, 1)[:, None], acc[count > 0].mean(axis=0))
        dims = min(self.dims, lifted.shape[1], len(lifted))
        reduced = PCA(n_components=dims, random_state=0).fit_transform(lifted)
        reduced /= reduced[:, :1].std() + 1e-9
        return np.hstack([2.0 * _position(s), reduced])


def make_extractor(name: str) -> Extractor:
    if name == "geometric":
        return GeometricExtractor()
    if name == "dinov2":
        return Dinov2Extractor()
    raise FeatureError(f"unknown feature extractor '{name}': choose one of {', '.join(EXTRACTORS)}")
