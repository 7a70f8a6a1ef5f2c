"""PyBullet simulation (the paper's component E in sim): the world (Franka Panda, table, objects with convex
collision parts, IK control, a constraint grasp, liquid particles), the three tasks and their expert, replay,
cameras, pose tracking, and per-client sessions for the sim service."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def quiet_fd(stream: object) -> Iterator[None]:
    """Send what C code writes to a stream's file descriptor (stdout or stderr) to /dev/null for a while:
    PyBullet prints its build time on import and V-HACD its progress, which would break a CLI's output."""
    try:
        fd = stream.fileno()  # type: ignore[attr-defined]
    except (AttributeError, OSError, ValueError):
        yield
        return
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), fd)
            yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)


with quiet_fd(sys.stderr):
    import pybullet  # noqa: F401
