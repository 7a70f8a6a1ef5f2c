"""Helpers shared by the benchmark scripts: a service started as its own process on a free loopback port, and a
process pool's map with a progress bar."""

from __future__ import annotations

import os
import secrets
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from multiprocessing.pool import Pool
from pathlib import Path
from typing import Any, TypeVar

import httpx
import numpy as np

from bench.stamp import ROOT

T = TypeVar("T")


def mapped(pool: Pool, fn: Callable[[Any], T], jobs: Sequence[Any], what: str) -> list[T]:
    """`pool.map(fn, jobs)` in order, one job at a time per process, with a progress bar on stderr."""
    from funcanon.progress import LoggedProgress

    out: list[T] = []
    with LoggedProgress() as bar:
        job = bar.add_task(what, total=len(jobs))
        for r in pool.imap(fn, jobs, chunksize=1):
            out.append(r)
            bar.advance(job)
    return out


def repo_path(path: Path) -> str:
    """`path` as results name it: relative to the repository where it lies inside it."""
    path = Path(path).resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def percentiles_ms(samples_s: list[float]) -> dict[str, float]:
    """p50, p99 and mean in milliseconds of latencies given in seconds."""
    ms = np.asarray(samples_s) * 1000.0
    return {"p50_ms": round(float(np.percentile(ms, 50)), 4), "p99_ms": round(float(np.percentile(ms, 99)), 4),
            "mean_ms": round(float(ms.mean()), 4), "n": len(ms)}


BENCH_KEY = secrets.token_hex(16)  # the client key of the services a benchmark starts (they ask for one)
BENCH_METADATA = (("authorization", f"Bearer {BENCH_KEY}"),)  # the same on a gRPC call


def bench_env() -> dict[str, str]:
    """What a service a benchmark starts needs to answer it: auth on, with the benchmark's key."""
    return {"FUNCANON_AUTH": "on", "FUNCANON_CLIENT_KEY": BENCH_KEY}


@contextmanager
def service(module: str, env: dict[str, str] | None = None, ready_path: str = "/healthz") -> Iterator[httpx.Client]:
    """`python -m MODULE` on a free port, with the benchmark's key; yields a keep-alive client that sends it, once
    `ready_path` answers 200."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    full_env = {**os.environ, "FUNCANON_PORT": str(port), "FUNCANON_HOST": "127.0.0.1", **bench_env(), **(env or {})}
    proc = subprocess.Popen([sys.executable, "-m", module], cwd=ROOT, env=full_env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60,
                          headers={"Authorization": f"Bearer {BENCH_KEY}"}) as client:
            deadline = time.monotonic() + 60
            while True:
                try:
                    if client.get(ready_path).status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise RuntimeError(f"{module} did not start")
                time.sleep(0.1)
            yield client
    finally:
        proc.terminate()
        proc.wait(timeout=10)
