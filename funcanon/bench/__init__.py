"""Benchmarks run from the CLI (`funcanon bench ...`) and bench/ scripts; `commit` stamps their results."""

from __future__ import annotations

import subprocess
from pathlib import Path


def commit(cwd: Path | None = None) -> str:
    """The short commit of the working tree (of `cwd`, else the current directory), or "unknown" outside git."""
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=cwd, capture_output=True, text=True)
    except OSError:
        return "unknown"
    return out.stdout.strip() or "unknown"
