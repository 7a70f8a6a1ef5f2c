"""PyBullet simulation (the paper's component E in sim): the world (Franka Panda, table, objects with convex
collision parts, IK control, a constraint grasp, liquid particles), the three tasks and their expert, replay,
cameras, pose tracking, and per-client sessions for the sim service."""

from __future__ import annotations

import os
import sys


def _import_pybullet_quietly() -> None:
    """PyBullet's C code prints its build time on import, which would break a CLI's one-line errors."""
    try:
        fd = sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):
        import pybullet
        return
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), fd)
            import pybullet  # noqa: F401
    finally:
        os.dup2(saved, fd)
        os.close(saved)


_import_pybullet_quietly()
