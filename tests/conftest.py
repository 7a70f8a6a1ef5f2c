"""Test-wide settings, which subprocesses inherit: compiled samplers go to a cache of the run's own, so that a
package compiled on this machine beforehand (`funcanon compile`) changes nothing a test sees; and the services a
test makes without keys answer (FUNCANON_AUTH=off), so that tests of what a route does need not carry one. The
keys themselves are tested with auth on: tests/services/test_auth.py, and the stack end to end (tests/test_stack.py),
which runs with the keys `funcanon stack up` makes."""

from __future__ import annotations

import os
import shutil
import tempfile

import pytest


def pytest_configure(config: pytest.Config) -> None:
    os.environ["FUNCANON_COMPILED_DIR"] = tempfile.mkdtemp(prefix="funcanon-compiled-")
    os.environ["FUNCANON_AUTH"] = "off"


def pytest_unconfigure(config: pytest.Config) -> None:
    shutil.rmtree(os.environ.pop("FUNCANON_COMPILED_DIR", ""), ignore_errors=True)
    os.environ.pop("FUNCANON_AUTH", None)
