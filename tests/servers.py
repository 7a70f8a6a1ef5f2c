"""Real servers on loopback for tests: a uvicorn app in a thread, on a free port; franky-sim (a MuJoCo Panda that
speaks libfranka's network protocol) in a process."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import httpx
import schemathesis
import uvicorn
from fastapi import FastAPI
from hypothesis import HealthCheck, given, settings

from services.common.processes import free_port


@contextmanager
def serve(app: FastAPI) -> Iterator[str]:
    """Serve `app` with uvicorn over a real socket; yields its base URL."""
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_config=None, lifespan="on"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        try:
            if httpx.get(url + "/healthz", timeout=1).status_code == 200:
                break
        except httpx.HTTPError:
            time.sleep(0.05)
    else:
        raise RuntimeError("test server did not start")
    try:
        yield url
    finally:
        server.should_exit = True
        thread.join(timeout=10)


def assert_no_server_errors(url: str, mode: schemathesis.GenerationMode, max_examples: int,
                            headers: dict[str, str] | None = None) -> None:
    """Schemathesis generates valid (positive) or invalid (negative) requests from the service's OpenAPI
    spec, sent with `headers` (a key); none may get a 5xx."""
    keyed: dict[str, Any] = {"headers": headers} if headers else {}
    schema = schemathesis.openapi.from_url(url + "/openapi.json", **keyed)
    ops = [op.ok() for op in schema.get_all_operations()]
    if mode == schemathesis.GenerationMode.NEGATIVE:  # a GET without parameters has no invalid input
        ops = [op for op in ops if op.method.upper() == "POST"]
    assert ops
    for op in ops:

        @given(case=op.as_strategy(generation_mode=mode))
        @settings(max_examples=max_examples, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        def check(case: schemathesis.Case) -> None:
            response = case.call(timeout=60, **keyed)
            assert response.status_code < 500, (case.path, case.body, response.status_code, response.text[:300])

        check()



def franky_sim_address(salt: int = 0) -> str:
    """A loopback address of this test process's own for franky-sim (libfranka's ports are fixed)."""
    return f"127.0.{(os.getpid() + salt) % 200 + 20}.{os.getpid() % 250 + 2}"


@contextmanager
def franky_sim(address: str) -> Iterator[str]:
    """franky-sim listening on `address`; yields it once the server says it is ready."""
    server = subprocess.Popen([sys.executable, "-m", "franky_sim.run_server", "--simulator", "mujoco",
                               "--hostname", address], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert server.stdout is not None
    deadline = time.monotonic() + 120
    for line in server.stdout:
        if "Connect to the server" in line or time.monotonic() > deadline:
            break
    try:
        if server.poll() is not None:
            raise RuntimeError("franky-sim did not start")
        yield address
    finally:
        server.terminate()
        server.wait(20)
