"""A picture of an alignment: the regions coloured, the accepted ones marked, the functional frame's axes."""

from __future__ import annotations

import io
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from funcanon.align import Alignment


def preview_png(a: Alignment, size_px: int = 900) -> bytes:
    """PNG bytes: two views of the surface sample, regions in colour (accepted ones large, outlined in black),
    the functional point and the frame's x (red), y (green), z (blue) axes, in the normalised object frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = a.surface
    pts = s.points
    cmap = plt.get_cmap("tab20")
    colours = cmap(a.regions % 20)
    grey = np.where(a.accepted[:, None], colours, 0.35 * colours + 0.65)
    length = 0.35 * s.size
    c, sn = np.cos(a.yaw_norm), np.sin(a.yaw_norm)
    axes = {"x": (np.array([c, sn, 0.0]), "red"), "y": (np.array([-sn, c, 0.0]), "green"),
            "z": (np.array([0.0, 0.0, 1.0]), "blue")}
    fig = plt.figure(figsize=(size_px / 100 * 2, size_px / 100), dpi=100)
    f = a.frame
    served = f"{f.part} ({f.confidence:.2f}{', fallback' if f.fallback else ''})" if f.found else "no part found"
    title = (f"{f.category or 'object'}: {f.action}/{f.role} -> {served}   "
             f"yaw {np.degrees(f.yaw):.1f} deg{'  (symmetric)' if f.symmetric else ''}   "
             f"{int(a.accepted.sum())} of {len(pts)} points accepted")
    lo = pts.min(axis=0)
    hi = pts.max(axis=0)
    mid, half = (lo + hi) / 2, (hi - lo).max() / 2 * 1.1
    for k, (elev, azim) in enumerate(((25, -60), (70, 30))):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        rest = ~a.accepted
        ax.scatter(*pts[rest].T, s=2, c=grey[rest], depthshade=False)
        ax.scatter(*pts[a.accepted].T, s=16, c=colours[a.accepted], edgecolors="black", linewidths=0.4,
                   depthshade=False)
        o = a.point_norm
        ax.scatter(*o, s=80, c="black", marker="*")
        for name, (d, col) in axes.items():
            ax.quiver(*o, *(d * length), color=col, linewidth=2.5, arrow_length_ratio=0.15)
            ax.text(*(o + d * length * 1.1), name, color=col)
        ax.set_xlim(mid[0] - half, mid[0] + half)
        ax.set_ylim(mid[1] - half, mid[1] + half)
        ax.set_zlim(max(lo[2], mid[2] - half), mid[2] + half)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=elev, azim=azim)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()
