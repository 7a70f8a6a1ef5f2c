"""`funcanon bench gateway`: the gateway on the launched stack. It runs pour tasks end to end (wall time, success,
the command rate to the driver and its jitter), one with the e-stop pressed half-way through its first step,
and the control loop alone on a sim session to time the watchdog's hold after a stream stops."""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from funcanon.datagen import file_sha256
from funcanon.robot.control import Command, ControlLoop
from funcanon.robot.safety import SafetyLayer
from services.common.auth import http_headers
from services.common.processes import ROOT
from services.gateway.drivers import SimDriver
from services.gateway.runner import TERMINAL
from services.stack import down, load, new_keys, up

SCENE = 5  # the sim scene's seed of issue 8's end-to-end task
POUR = {"instruction": "pour water from the kettle into the cup", "sim": {"seed": SCENE}}


def parse_scenes(text: str) -> list[int]:
    """The sim scenes' seeds from "5", "0-9" or "0,3,7"; ValueError says what is wrong."""
    try:
        seeds = [s for part in text.split(",") for s in
                 (range(int(part.split("-")[0]), int(part.split("-")[1]) + 1) if "-" in part else [int(part)])]
    except (ValueError, IndexError):
        raise ValueError(f"--scenes '{text}': give a seed (5), a range (0-9) or a list (0,3,7)") from None
    if not seeds or min(seeds) < 0:
        raise ValueError(f"--scenes '{text}': the seeds must be whole numbers of 0 or more, the range not empty")
    return seeds


def key_headers(keys: dict[str, str], role: str = "client") -> dict[str, str]:
    """The headers of a call with the stack's client (or operator) key."""
    return http_headers(keys[f"FUNCANON_{role.upper()}_KEY"])


def run_task(url: str, body: dict[str, Any], during: Callable[[str], object] | None = None,
             timeout_s: float = 180, headers: dict[str, str] | None = None) -> tuple[dict[str, Any], float]:
    """Post a task to the gateway at `url` (with `headers`: a key) and poll it to its end: the final task and the
    seconds it took. `during(task_id)` runs once, a second after the first step began (an e-stop, a cancel, a
    killed worker)."""
    t0 = time.monotonic()
    task_id = httpx.post(url + "/tasks", json=body, timeout=10, headers=headers).raise_for_status().json()["id"]
    fired = False
    while time.monotonic() - t0 < timeout_s:
        task = httpx.get(f"{url}/tasks/{task_id}", timeout=10, headers=headers).json()
        if task["status"] in TERMINAL:
            return task, time.monotonic() - t0
        if during is not None and not fired and task["step"] is not None:
            time.sleep(1.0)
            during(task_id)
            fired = True
        time.sleep(0.1)
    raise RuntimeError(f"task {task_id} did not end in {timeout_s} s")


def _loop_event(task: dict[str, Any]) -> dict[str, Any]:
    """The control loop's numbers (absent when a task failed before its loop started)."""
    return next((e for e in task["events"] if e["event"] == "loop"),
                {"command_rate_hz": None, "jitter_p99_ms": None, "safety": {}, "estop_ms": None})


def watchdog_holds(sim_target: str, rate_hz: float, watchdog_ms: float, trials: int = 5,
                   key: str | None = None) -> list[float]:
    """The control loop on a sim session: a short stream, then silence; how long past its deadline the watchdog
    took to hold, per trial."""
    out = []
    for k in range(trials):
        driver = SimDriver(sim_target, "pour", seed=k, rate_hz=rate_hz, key=key)
        loop = ControlLoop(driver, SafetyLayer(), rate_hz, watchdog_ms).start()
        try:
            p, q = driver.pose()
            loop.push([Command(np.add(p, [0.0, 0.0005 * i, 0.0]), q, False) for i in range(1, 21)])
            deadline = time.monotonic() + 5
            while loop.closed_reason is None and time.monotonic() < deadline:
                time.sleep(0.005)
        finally:
            loop.stop()
            driver.close()
        if loop.stats.watchdog_hold_ms is not None:
            out.append(loop.stats.watchdog_hold_ms)
    return out


def run(runs: int = 3, port_offset: int = 12000, log: Callable[[str], None] = print,
        scenes: list[int] | None = None) -> dict[str, Any]:
    """`runs` pours end to end, run k on the scene of seed `scenes[k % len(scenes)]` (default: the issue's task, seed
    5, every time) with the policy's noise of seed k (`policy_seed`: a run can be repeated), then one e-stopped
    pour and the watchdog's trials."""
    scenes = scenes or [SCENE]
    with tempfile.TemporaryDirectory(prefix="funcanon-gateway-") as tmp:
        keys = new_keys()  # the stack's own, kept nowhere
        services = load(port_offset=port_offset, environ={**os.environ, **keys})
        client, operator = key_headers(keys), key_headers(keys, "operator")
        by_name = {s.name: s for s in services}
        up(services, Path(tmp), log=log)
        try:
            url = f"http://127.0.0.1:{by_name['gateway'].ports[0]}"
            gw = by_name["gateway"].env
            tasks = []
            for k in range(runs):
                seed = scenes[k % len(scenes)]
                task, seconds = run_task(url, {**POUR, "sim": {"seed": seed}, "policy_seed": k}, headers=client)
                loop = _loop_event(task)
                tasks.append({"scene_seed": seed, "policy_seed": k, "status": task["status"],
                              "failure": task["failure"], "seconds": round(seconds, 2),
                              "command_rate_hz": loop["command_rate_hz"], "jitter_p99_ms": loop["jitter_p99_ms"],
                              "safety": loop["safety"], "scheduling": loop.get("scheduling"),
                              "timing": loop.get("timing"),
                              # per step: chunks, their latency, where the hand ended against where it was sent
                              "steps": [{k: v for k, v in e.items() if k not in ("event", "t", "seq")}
                                        for e in task["events"] if e["event"] == "step_done"]})
                log(f"pour {k + 1}/{runs} (scene {seed}): {task['status']} in {seconds:.1f} s "
                    f"({task['failure'] or 'ok'}); {loop['command_rate_hz']} Hz, jitter p99 {loop['jitter_p99_ms']} ms")
            stopped, _ = run_task(url, POUR, during=lambda _: httpx.post(url + "/estop", timeout=10, headers=client),
                                  headers=client)
            httpx.post(url + "/estop/reset", timeout=10, headers=operator)
            estop_ms = _loop_event(stopped)["estop_ms"]
            log(f"e-stop: held after {'-' if estop_ms is None else f'{estop_ms:.1f}'} ms ({stopped['failure']})")
            holds = watchdog_holds(gw["FUNCANON_SIM_TARGET"], float(gw["FUNCANON_RATE_HZ"]),
                                   float(gw["FUNCANON_WATCHDOG_MS"]), key=keys["FUNCANON_CLIENT_KEY"])
            log(f"watchdog: held {np.round(holds, 2).tolist()} ms past its deadline")
        finally:
            down(Path(tmp), log=lambda _: None)
    # what the stack served (docker-compose.yml's, as written there): the launcher runs the services in ROOT, where a
    # relative path is
    served = by_name["policy"].env["FUNCANON_CKPT"]
    return {**summarise(tasks, holds, estop_ms, float(gw["FUNCANON_RATE_HZ"]), float(gw["FUNCANON_WATCHDOG_MS"])),
            "policy_checkpoint": {"path": served, "sha256": file_sha256(ROOT / served)}}


def summarise(tasks: list[dict[str, Any]], holds: list[float], estop_ms: float | None, rate_hz: float,
              watchdog_ms: float) -> dict[str, Any]:
    """The bench's figures from its runs: medians over the pours whose control loop ran (a grasp can fail before
    it), the watchdog's worst hold, the e-stop's latency (None where no hold was recorded), each rounded."""
    ok = [t for t in tasks if t["status"] == "succeeded"]
    looped = [t for t in tasks if t["command_rate_hz"] is not None]

    def median(key: str, places: int) -> float | None:
        return round(float(np.median([t[key] for t in looped])), places) if looped else None

    return {"command_rate_hz": median("command_rate_hz", 1), "jitter_p99_ms": median("jitter_p99_ms", 3),
            "watchdog_hold_ms": round(float(max(holds)), 3) if holds else None,
            "estop_ms": None if estop_ms is None else round(float(estop_ms), 3),
            "e2e_seconds": round(float(np.median([t["seconds"] for t in tasks])), 2),
            "e2e_success": round(len(ok) / len(tasks), 3),
            "e2e_runs": tasks, "rate_hz": rate_hz, "watchdog_ms": watchdog_ms, "watchdog_holds_ms": holds}
