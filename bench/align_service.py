"""Aligner service latency on loopback: a cached answer (target p99 <= 5 ms), by upload and by mesh key.

Run: .venv/bin/python bench/align_service.py [--calls N]; needs Redis at REDIS_URL. Writes
bench/results/align_service.json.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import platform
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from funcanon.objects import make_object  # noqa: E402

FIELDS = {"action": "grasp", "role": "passive", "category": "mug"}


def stats(samples: list[float]) -> dict[str, float]:
    ms = np.asarray(samples) * 1000
    return {"p50_ms": round(float(np.percentile(ms, 50)), 3), "p99_ms": round(float(np.percentile(ms, 99)), 3),
            "n": len(ms)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--calls", type=int, default=1000)
    args = ap.parse_args()
    buf = io.BytesIO()
    make_object("mug", 3).mesh.export(buf, file_type="obj")
    mesh = buf.getvalue()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "FUNCANON_PORT": str(port), "FUNCANON_LOG_LEVEL": "WARNING",
           "FUNCANON_REDIS_URL": os.environ.get("REDIS_URL", "redis://127.0.0.1:6379/0")}
    proc = subprocess.Popen([sys.executable, "-m", "services.aligner"], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    try:
        with httpx.Client(base_url=url, timeout=60) as c:
            for _ in range(300):
                try:
                    if c.get("/readyz").status_code == 200:
                        break
                except httpx.HTTPError:
                    time.sleep(0.1)
            t0 = time.perf_counter()
            first = c.post("/align", data=FIELDS, files={"file": ("mug.obj", mesh)})
            cold_s = time.perf_counter() - t0
            first.raise_for_status()
            key = first.json()["mesh_sha256"]
            ready = c.get("/readyz").json()
            upload, by_key = [], []
            for _ in range(50):
                c.post("/align", data=FIELDS, files={"file": ("mug.obj", mesh)})
            for _ in range(args.calls):
                t0 = time.perf_counter()
                r = c.post("/align", data=FIELDS, files={"file": ("mug.obj", mesh)})
                upload.append(time.perf_counter() - t0)
                assert r.status_code == 200
                t0 = time.perf_counter()
                r = c.post("/align", data={**FIELDS, "mesh_key": key})
                by_key.append(time.perf_counter() - t0)
                assert r.status_code == 200
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    up, bk = stats(upload), stats(by_key)
    result = {
        "bench": "align_service", "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores", "redis": ready,
        "mesh": {"category": "mug", "faces": 2720, "obj_bytes": len(mesh)},
        "cold_first_request_s": round(cold_s, 3),
        "cached_with_upload": {**up, "target_p99_ms": 5.0, "meets_target": up["p99_ms"] <= 5.0},
        "cached_by_mesh_key": {**bk, "target_p99_ms": 5.0, "meets_target": bk["p99_ms"] <= 5.0},
        "note": "sequential requests from one keep-alive client; uvicorn single worker; the cached path reads "
                "the upload, hashes it and answers from Redis without parsing the mesh",
    }
    out = ROOT / "bench" / "results" / "align_service.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
