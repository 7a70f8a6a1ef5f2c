"""Why the gateway's command rate and jitter miss on this machine: the 100 Hz control loop driving the sim service
(gRPC, the pour scene) alone, beside a busy Python thread in its own process (the gateway's event loop, turning
chunks into commands) at Python's GIL switch interval of 5 ms and at the gateway's 0.5 ms, and with both cores
taken by other processes (the policy worker and the sim's tracking, on a 2-core machine), at their normal
priority and at nice 10, and with the loop's thread under the real-time scheduler (SCHED_FIFO 10, the gateway's
default).

Run: .venv/bin/python -m bench.control_loop [--seconds 6] [--record]; writes control_loop.{json,md}
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import time
from typing import Any

import numpy as np

from bench.common import BENCH_KEY, service
from bench.stamp import add_output_options, commit, output
from funcanon.robot.control import Command, ControlLoop
from funcanon.robot.safety import Limits, SafetyLayer
from services.common.processes import free_port
from services.gateway.drivers import SimDriver

CONDITIONS = {  # name -> (GIL switch interval s, a busy thread in the loop's process, busy processes beside it,
    # their nice value, the loop thread's SCHED_FIFO priority or 0)
    "alone": (0.005, False, 0, 0, 0),
    "busy thread, switch 5 ms (Python's default)": (0.005, True, 0, 0, 0),
    "busy thread, switch 0.5 ms (the gateway's)": (0.0005, True, 0, 0, 0),
    "both cores busy, switch 0.5 ms": (0.0005, False, 2, 0, 0),
    "both cores busy at nice 10": (0.0005, False, 2, 10, 0),
    "both cores busy, loop at SCHED_FIFO 10 (the gateway's)": (0.0005, False, 2, 0, 10),
    "both cores busy and a busy thread, loop at SCHED_FIFO 10": (0.0005, True, 2, 0, 10),
}


def _busy(stop: threading.Event) -> None:
    while not stop.is_set():
        sum(range(1000))


def run(target: str, seconds: float, switch_s: float, thread: bool, hogs: int, nice: int, priority: int
        ) -> dict[str, Any]:
    """Hold the arm's pose at 100 Hz for `seconds` under one condition; rate and jitter between commands sent."""
    procs = [subprocess.Popen(["nice", "-n", str(nice), sys.executable, "-c", "while True: pass"])
             for _ in range(hogs)]
    stop = threading.Event()
    busy = threading.Thread(target=_busy, args=(stop,), daemon=True)
    before = sys.getswitchinterval()
    sys.setswitchinterval(switch_s)
    driver = SimDriver(target, "pour", seed=5, key=BENCH_KEY)
    try:
        if thread:
            busy.start()
        pos, quat = driver.pose()
        loop = ControlLoop(driver, SafetyLayer(Limits()), rate_hz=100, priority=priority).start()
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            loop.push([Command(pos, quat, False)] * 20)
            time.sleep(0.1)
        loop.stop()
    finally:
        stop.set()
        sys.setswitchinterval(before)
        driver.close()
        for p in procs:
            p.kill()
            p.wait()
    jitter = loop.stats.jitter_ms(0.01)
    return {"command_rate_hz": round(loop.stats.command_rate_hz, 1),
            "jitter_p50_ms": round(float(np.percentile(jitter, 50)), 2),
            "jitter_p99_ms": round(float(np.percentile(jitter, 99)), 2), "scheduling": loop.realtime}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=6.0)
    add_output_options(parser, "control_loop")
    args = parser.parse_args()
    grpc_port = free_port()
    rows = {}
    with service("services.sim", {"FUNCANON_GRPC_PORT": str(grpc_port)}):
        for name, condition in CONDITIONS.items():
            rows[name] = run(f"127.0.0.1:{grpc_port}", args.seconds, *condition)
            print(f"{name}: {rows[name]}", file=sys.stderr)
    out = output(args, "control_loop")
    result = {"bench": "control_loop", "commit": commit(), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
              "command": f"python -m bench.control_loop --seconds {args.seconds:g}",
              "targets": {"command_rate_hz": 100, "jitter_p99_ms": 5}, "conditions": rows}
    (out / "control_loop.json").write_text(json.dumps(result, indent=1) + "\n")
    lines = ["| condition | command rate (Hz) | jitter p50 (ms) | jitter p99 (ms) |", "|---|---|---|---|"]
    lines += [f"| {n} | {r['command_rate_hz']} | {r['jitter_p50_ms']} | {r['jitter_p99_ms']} |"
              for n, r in rows.items()]
    (out / "control_loop.md").write_text(f"# The control loop on the sim service (`{result['command']}`, "
                                         f"{result['date']})\n\n" + "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
