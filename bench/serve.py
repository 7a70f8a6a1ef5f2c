"""`funcanon bench serve`: the policy service under load. It starts what it needs (a private Redis unless one is
given, the gRPC front-end, worker processes), stores a few meshes as the aligner would, and runs closed-loop
gRPC clients (each sends its next request when its last is answered) for each client count, batched and with
max_batch=1. A last run kills one of two workers with SIGKILL half-way through. It also reports the workers'
peak resident memory."""

from __future__ import annotations

import asyncio
import os
import re
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import grpc
import httpx
import numpy as np
import redis
from grpc_health.v1 import health_pb2, health_pb2_grpc

from bench.common import BENCH_KEY, BENCH_METADATA, bench_env
from funcanon.objects import make_object
from funcanon.policy.config import DEFAULT_CKPT
from services.common.cache import ByteStore
from services.common.grpc_setup import KEEPALIVE
from services.common.meshes import MeshStore
from services.common.processes import RedisServer, free_port, start_module, wait_for
from services.gen.funcanon.v1 import policy_pb2, policy_pb2_grpc
from services.policy.streams import BATCH_SIZES

POSE = [0.05, 0.0, 0.15, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0] * 2
SCENES = [("grasp", "", "cup"), ("grasp", "", "kettle"), ("pour", "kettle", "cup"), ("grasp", "", "bowl")]


class Stack:
    """Redis, the front-end and the workers, as local processes."""

    def __init__(self, work: Path, ckpt: Path, redis_url: str | None, claim_idle_ms: int) -> None:
        self.work = work
        self.own_redis = RedisServer().start() if redis_url is None else None
        self.redis_url = redis_url or self.own_redis.url  # type: ignore[union-attr]
        self.grpc_port, self.http_port = free_port(), free_port()
        self.env = {"FUNCANON_REDIS_URL": self.redis_url, "FUNCANON_CKPT": str(ckpt), "FUNCANON_HOST": "127.0.0.1",
                    "FUNCANON_GRPC_PORT": str(self.grpc_port), "FUNCANON_PORT": str(self.http_port),
                    "FUNCANON_CLAIM_IDLE_MS": str(claim_idle_ms), "FUNCANON_LOG_LEVEL": "WARNING", **bench_env()}
        self.keys = self._store_meshes()
        self.frontend = start_module("services.policy", self.env, work / "frontend.log")
        self.workers: list[subprocess.Popen[bytes]] = []
        self.target = f"127.0.0.1:{self.grpc_port}"
        channel = grpc.insecure_channel(self.target)
        health = health_pb2_grpc.HealthStub(channel)

        def serving() -> bool:
            try:
                return health.Check(health_pb2.HealthCheckRequest(), timeout=1).status == 1
            except grpc.RpcError:
                return False

        wait_for(serving, 90, f"the policy front-end did not start (see {work / 'frontend.log'})")
        channel.close()

    def _store_meshes(self) -> dict[str, str]:
        store = MeshStore(ByteStore(self.redis_url))
        keys = {}
        for category in {c for _, a, o in SCENES for c in (a, o) if c}:
            path = self.work / f"{category}.obj"
            make_object(category, 1).mesh.export(path)
            keys[category] = store.add(path.read_bytes(), "obj")
        return keys

    def start_workers(self, n: int, max_batch: int) -> None:
        env = {**self.env, "FUNCANON_MAX_BATCH": str(max_batch), "FUNCANON_TORCH_THREADS": "1"}
        self.workers = [start_module("services.policy.worker", env, self.work / f"worker{k}.log") for k in range(n)]

    def worker_peak_rss_mb(self) -> float:
        """The largest peak resident memory (VmHWM) of the live workers, in MB."""
        peaks = []
        for w in self.workers:
            try:
                status = Path(f"/proc/{w.pid}/status").read_text()
            except OSError:
                continue
            m = re.search(r"^VmHWM:\s+(\d+) kB", status, re.M)
            if m:
                peaks.append(int(m.group(1)) / 1024)
        return round(max(peaks), 1) if peaks else float("nan")

    def stop_workers(self) -> None:
        for w in self.workers:
            w.terminate()
        for w in self.workers:
            w.wait(30)
        self.workers = []

    def duplicates_dropped(self) -> int:
        text = httpx.get(f"http://127.0.0.1:{self.http_port}/metrics", timeout=10,
                         headers={"Authorization": f"Bearer {BENCH_KEY}"}).text
        m = re.search(r"^funcanon_policy_duplicate_replies (\S+)$", text, re.M)
        return int(float(m.group(1))) if m else 0

    def batch_sizes(self, reset: bool = False) -> dict[str, int]:
        client = redis.Redis.from_url(self.redis_url)
        sizes = {k.decode(): int(v) for k, v in client.hgetall(BATCH_SIZES).items()}  # type: ignore[union-attr]
        if reset:
            client.delete(BATCH_SIZES)
        return dict(sorted(sizes.items(), key=lambda kv: int(kv[0])))

    def close(self) -> None:
        self.stop_workers()
        self.frontend.terminate()
        self.frontend.wait(30)
        if self.own_redis is not None:
            self.own_redis.stop()


def observation(keys: dict[str, str], client: int, k: int) -> policy_pb2.PolicyObservation:
    verb, actor, obj = SCENES[client % len(SCENES)]
    return policy_pb2.PolicyObservation(relative_pose=POSE, verb=verb, actor_mesh_key=keys.get(actor, ""),
                                        object_mesh_key=keys[obj], timestamp=time.time(),
                                        step_index=client * 1_000_000 + k, seed=k)


async def load(target: str, keys: dict[str, str], clients: int, duration_s: float,
               during: Callable[[], None] | None = None) -> dict[str, Any]:
    """Closed-loop clients for `duration_s`; latencies of answered calls, lost (no chunk) and duplicated (a chunk
    that answers another call) counts. `during` runs half-way through."""
    latencies: list[float] = []
    lost = duplicated = 0
    async with grpc.aio.insecure_channel(target, options=KEEPALIVE) as channel:
        stub = policy_pb2_grpc.PolicyServiceStub(channel)
        end = time.monotonic() + duration_s

        async def client(i: int) -> None:
            nonlocal lost, duplicated
            k = 0
            while time.monotonic() < end:
                obs = observation(keys, i, k)
                t0 = time.perf_counter()
                try:
                    chunk = await stub.Predict(policy_pb2.PredictRequest(observation=obs), timeout=60,
                                               metadata=BENCH_METADATA)
                    latencies.append((time.perf_counter() - t0) * 1000)
                    duplicated += chunk.step_index != obs.step_index
                except grpc.aio.AioRpcError:
                    lost += 1
                k += 1

        if during is not None:
            asyncio.get_running_loop().call_later(duration_s / 2, during)
        t0 = time.perf_counter()
        await asyncio.gather(*[client(i) for i in range(clients)])
        elapsed = time.perf_counter() - t0
    lat = np.array(latencies) if latencies else np.array([np.nan])
    return {"clients": clients, "throughput_per_s": round(len(latencies) / elapsed, 2),
            "p50_ms": round(float(np.percentile(lat, 50)), 2), "p99_ms": round(float(np.percentile(lat, 99)), 2),
            "answered": len(latencies), "lost": lost, "duplicated": duplicated}


def run(clients: list[int], duration_s: float, work: Path, ckpt: Path = DEFAULT_CKPT, workers: int = 2,
        redis_url: str | None = None, kill: bool = True, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Every client count with max_batch 64 and 1, then (with `kill`) the largest count with one of two workers
    killed half-way."""
    work.mkdir(parents=True, exist_ok=True)
    stack = Stack(work, ckpt, redis_url, claim_idle_ms=2000)
    results: list[dict[str, Any]] = []
    out: dict[str, Any] = {"results": results}
    try:
        for max_batch in (64, 1):
            stack.start_workers(workers, max_batch)
            log(f"max_batch={max_batch}: {workers} workers starting")
            asyncio.run(load(stack.target, stack.keys, len(SCENES), 4.0))  # warm-up: models loaded, clouds aligned
            stack.batch_sizes(reset=True)
            for n in clients:
                before = stack.duplicates_dropped()
                r = asyncio.run(load(stack.target, stack.keys, n, duration_s))
                r.update(max_batch=max_batch, batch_sizes=stack.batch_sizes(reset=True),
                         duplicate_replies_dropped=stack.duplicates_dropped() - before)
                results.append(r)
                out["worker_peak_rss_mb"] = max(out.get("worker_peak_rss_mb", 0.0), stack.worker_peak_rss_mb())
                log(f"  {n:3d} clients: {r['throughput_per_s']:7.1f} chunks/s, p50 {r['p50_ms']:.0f} ms, "
                    f"p99 {r['p99_ms']:.0f} ms, lost {r['lost']}, duplicated {r['duplicated']}")
            stack.stop_workers()
        if kill and workers >= 2:
            stack.start_workers(2, 64)
            asyncio.run(load(stack.target, stack.keys, len(SCENES), 4.0))
            stack.batch_sizes(reset=True)
            victim = stack.workers[0]
            before = stack.duplicates_dropped()
            log(f"max_batch=64, {max(clients)} clients, one of two workers killed after {duration_s / 2:.0f} s")
            r = asyncio.run(load(stack.target, stack.keys, max(clients), duration_s,
                                 during=lambda: os.kill(victim.pid, signal.SIGKILL)))
            r.update(max_batch=64, batch_sizes=stack.batch_sizes(reset=True), killed_worker=victim.wait(10) < 0,
                     duplicate_replies_dropped=stack.duplicates_dropped() - before)
            out["worker_killed"] = r
            log(f"  lost {r['lost']}, duplicated {r['duplicated']}, duplicate replies dropped "
                f"{r['duplicate_replies_dropped']}, p99 {r['p99_ms']:.0f} ms")
    finally:
        stack.close()
    return out


def summary(out: dict[str, Any]) -> dict[str, Any]:
    """The issue's targets, from a run's results."""
    rows = {(r["clients"], r["max_batch"]): r for r in out["results"]}
    top = max(c for c, _ in rows)
    single = rows.get((min(c for c, _ in rows), 64))
    batched, unbatched = rows.get((top, 64)), rows.get((top, 1))
    s: dict[str, Any] = {}
    if batched and unbatched:
        s["batched_over_unbatched_at_max_clients"] = round(batched["throughput_per_s"] /
                                                           max(unbatched["throughput_per_s"], 1e-9), 2)
    if batched and single:
        s["p99_at_max_clients_over_single_client_p50"] = round(batched["p99_ms"] / max(single["p50_ms"], 1e-9), 2)
    s["lost"] = sum(r["lost"] for r in out["results"]) + out.get("worker_killed", {}).get("lost", 0)
    s["duplicated"] = sum(r["duplicated"] for r in out["results"]) + out.get("worker_killed", {}).get("duplicated", 0)
    s["worker_peak_rss_mb"] = out.get("worker_peak_rss_mb")
    return s


def markdown(out: dict[str, Any]) -> str:
    lines = ["| clients | max_batch | chunks/s | p50 ms | p99 ms | lost | duplicated | batch sizes |",
             "|---|---|---|---|---|---|---|---|"]
    for r in out["results"]:
        sizes = ", ".join(f"{k}: {v}" for k, v in r["batch_sizes"].items())
        lines.append(f"| {r['clients']} | {r['max_batch']} | {r['throughput_per_s']} | {r['p50_ms']} | "
                     f"{r['p99_ms']} | {r['lost']} | {r['duplicated']} | {sizes} |")
    k = out.get("worker_killed")
    if k:
        lines += ["", f"One of two workers killed (SIGKILL) half-way, {k['clients']} clients: {k['answered']} "
                      f"answered, lost {k['lost']}, duplicated {k['duplicated']}, duplicate replies dropped by "
                      f"the front-end {k['duplicate_replies_dropped']}, p99 {k['p99_ms']} ms."]
    return "\n".join(lines)
