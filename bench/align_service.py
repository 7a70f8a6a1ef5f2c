"""Aligner service latency on loopback: a cached answer (target p99 <= 5 ms), by upload and by mesh key.

Run: .venv/bin/python -m bench.align_service [--calls N]; needs Redis at REDIS_URL. Writes
out/bench/align_service/align_service.json (bench/results/align_service/ with --record).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import platform
import time

from bench.common import percentiles_ms, service
from bench.stamp import add_output_options, commit, output
from funcanon.objects import make_object

FIELDS = {"action": "grasp", "role": "passive", "category": "mug"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--calls", type=int, default=1000)
    add_output_options(ap, "align_service")
    args = ap.parse_args()
    buf = io.BytesIO()
    make_object("mug", 3).mesh.export(buf, file_type="obj")
    mesh = buf.getvalue()
    env = {"FUNCANON_LOG_LEVEL": "WARNING",
           "FUNCANON_REDIS_URL": os.environ.get("REDIS_URL", "redis://127.0.0.1:6379/0")}
    with service("services.aligner", env) as c:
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
    up, bk = percentiles_ms(upload), percentiles_ms(by_key)
    result = {
        "bench": "align_service", "commit": commit(), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores", "redis": ready,
        "mesh": {"category": "mug", "faces": 2720, "obj_bytes": len(mesh)},
        "cold_first_request_s": round(cold_s, 3),
        "cached_with_upload": {**up, "target_p99_ms": 5.0, "meets_target": up["p99_ms"] <= 5.0},
        "cached_by_mesh_key": {**bk, "target_p99_ms": 5.0, "meets_target": bk["p99_ms"] <= 5.0},
        "note": "sequential requests from one keep-alive client; uvicorn single worker; the cached path reads "
                "the upload, hashes it and answers from Redis without parsing the mesh",
    }
    out = output(args, "align_service") / "align_service.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
