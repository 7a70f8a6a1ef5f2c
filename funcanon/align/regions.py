"""Part-aware region proposal: cluster per-point features into candidate regions (scikit-learn KMeans)."""

from __future__ import annotations

import numpy as np
from sklearn.cluster import KMeans

DEFAULT_REGIONS = 20


def propose_regions(features: np.ndarray, n_regions: int = DEFAULT_REGIONS, seed: int = 0) -> np.ndarray:
    """Region id per point (0..M-1), from features already scaled to comparable ranges."""
    m = int(min(n_regions, len(np.unique(features.round(6), axis=0))))
    km = KMeans(n_clusters=max(m, 1), n_init=3, random_state=seed)
    return km.fit_predict(features).astype(int)
