"""Test-wide settings: compiled samplers go to a cache of the run's own, so that a package compiled on this
machine beforehand (`funcanon compile`) changes nothing a test sees; subprocesses inherit the setting."""

from __future__ import annotations

import os
import shutil
import tempfile

import pytest


def pytest_configure(config: pytest.Config) -> None:
    os.environ["FUNCANON_COMPILED_DIR"] = tempfile.mkdtemp(prefix="funcanon-compiled-")


def pytest_unconfigure(config: pytest.Config) -> None:
    shutil.rmtree(os.environ.pop("FUNCANON_COMPILED_DIR", ""), ignore_errors=True)
