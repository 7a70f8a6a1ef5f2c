"""Decomposition latency: the library's rules backend, and POST /decompose over loopback HTTP.

Targets (issue 2): p99 <= 2 ms for the library call, <= 10 ms over HTTP. Writes decompose.json.
Run: .venv/bin/python -m bench.decompose [--calls N]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

from bench.common import percentiles_ms, service
from bench.stamp import add_output_options, commit, output
from funcanon.decompose import decompose

INSTRUCTIONS = [
    "pour water from the teapot into the cup",
    "Stuck red cup into blue cup, then stuck green cup into blue cup.",
    "put the apple in the bowl and the pear in the basket",
    "Please pick up the dolomiti bear and put it in the basket",
    "use the watering can to water the plant pot",
    "fill the mug with water from the kettle, then pour into the bowl",
    "stack the red block on the blue block and then the green block on the red block",
    "take the mustard bottle to the cupboard",
]


def bench_library(calls: int) -> dict[str, float]:
    for text in INSTRUCTIONS * 20:
        decompose(text)
    samples = []
    for i in range(calls):
        text = INSTRUCTIONS[i % len(INSTRUCTIONS)]
        t0 = time.perf_counter()
        decompose(text)
        samples.append(time.perf_counter() - t0)
    return percentiles_ms(samples)


def bench_http(calls: int) -> dict[str, float]:
    with service("services.decomposer") as client:
        for text in INSTRUCTIONS * 20:
            client.post("/decompose", json={"instruction": text})
        samples = []
        for i in range(calls):
            body = {"instruction": INSTRUCTIONS[i % len(INSTRUCTIONS)]}
            t0 = time.perf_counter()
            r = client.post("/decompose", json=body)
            samples.append(time.perf_counter() - t0)
            assert r.status_code == 200, r.text
    return percentiles_ms(samples)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--calls", type=int, default=3000)
    add_output_options(ap, "decompose")
    args = ap.parse_args()
    lib = bench_library(args.calls)
    http = bench_http(args.calls)
    result = {
        "bench": "decompose", "commit": commit(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}",
        "library_rules": {**lib, "target_p99_ms": 2.0, "meets_target": lib["p99_ms"] <= 2.0},
        "http_loopback": {**http, "target_p99_ms": 10.0, "meets_target": http["p99_ms"] <= 10.0,
                          "note": "one keep-alive client, sequential requests, uvicorn single worker, JSON logs on"},
    }
    (output(args, "decompose") / "decompose.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
