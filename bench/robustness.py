"""The stack as a bad day would try it, with its keys (`funcanon stack up`'s launcher, ports shifted): the
gateway's memory before and after many finished tasks and whether their records outlive a gateway restart; each
service killed (-9) in the middle of a pour — how soon the task fails, with which reason, and whether the next
task is accepted once the supervisor has started the service again; and the control loop's rate and jitter during
a pour while hundreds of requests hit the gateway at once.

Run: .venv/bin/python -m bench.robustness [--tasks 500] [--clients 600] [--record]; writes robustness.{json,md}
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import redis

from bench.gateway import POUR, key_headers, run_task
from bench.stamp import add_output_options, commit, output
from services.policy.streams import WORKERS
from services.stack import Service, down, load, new_keys, status, up, wait_healthy

LONG_POUR = {"instruction": "pour water from the mug into the bowl", "sim": {"seed": 5}}  # its grasp runs for seconds
QUICK = {"instruction": "pour water from the dolomiti bear into the cup"}  # fails once the sim's scene is made
KILLED = ("sim", "policy", "policy-worker", "aligner", "redis")


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _wait_back(state: Path, svc: Service, before: int, since: float, timeout_s: float = 120) -> tuple[float, bool]:
    """Once the supervisor has started `svc` again: how long after `since` (wall time) it did, and whether its
    healthcheck then passes."""
    deadline = time.monotonic() + timeout_s
    while status(state)["services"][svc.name]["restarts"] <= before:
        if time.monotonic() > deadline:
            return float("nan"), False
        time.sleep(0.2)
    started = json.loads((state / "stack.json").read_text())["services"][svc.name]["procs"][0]["started"]
    healthy = wait_healthy(svc, state, timeout_s)
    if svc.name == "policy-worker":  # its healthcheck's file may be the killed one's: wait for the new one's beat
        client = redis.Redis.from_url(svc.env["FUNCANON_REDIS_URL"])
        while not client.zrangebyscore(WORKERS, started, "+inf") and time.monotonic() < deadline:
            time.sleep(0.2)
    return started - since, healthy


def memory(url: str, state: Path, services: dict[str, Service], headers: dict[str, str], tasks: int,
           log: Any) -> dict[str, Any]:
    """Gateway RSS before and after `tasks` finished tasks; how many of their records a restarted gateway reads."""
    pid = status(state)["services"]["gateway"]["pids"][0]
    run_task(url, QUICK, headers=headers)  # the first task's imports and connections, not counted
    before, ids, t0 = rss_mb(pid), [], time.monotonic()
    for k in range(tasks):
        task, _ = run_task(url, QUICK, headers=headers)
        ids.append(task["id"])
        if (k + 1) % 50 == 0:
            log(f"memory: {k + 1}/{tasks} tasks, gateway RSS {rss_mb(pid):.0f} MB")
    after = rss_mb(pid)
    restarts = status(state)["services"]["gateway"]["restarts"]
    killed = time.time()
    os.kill(pid, signal.SIGKILL)
    back_s, _ = _wait_back(state, services["gateway"], restarts, killed)
    readable = sum(httpx.get(f"{url}/tasks/{i}", headers=headers, timeout=10).status_code == 200 for i in ids)
    return {"tasks": tasks, "task": QUICK["instruction"], "rss_before_mb": round(before, 1),
            "rss_after_mb": round(after, 1), "rss_growth_mb": round(after - before, 1),
            "seconds": round(time.monotonic() - t0, 1), "gateway_back_s": round(back_s, 1),
            "records_read_after_restart": readable}


def fault(url: str, state: Path, svc: Service, headers: dict[str, str], log: Any) -> dict[str, Any]:
    """kill -9 of `svc`'s first process a second into a pour's first step."""
    name = svc.name
    before = status(state)["services"][name]["restarts"]
    killed_at: list[float] = []

    def kill(_: str) -> None:
        killed_at.append(time.time())
        os.kill(status(state)["services"][name]["pids"][0], signal.SIGKILL)

    task, _ = run_task(url, LONG_POUR, during=kill, headers=headers)
    ended = next(e for e in reversed(task["events"]) if e["event"] == "status")
    back_s, healthy = _wait_back(state, svc, before, killed_at[0] if killed_at else time.time())
    after, _ = run_task(url, {**POUR, "policy_seed": 0}, headers=headers)
    row = {"killed": name, "status": task["status"], "failure": task["failure"],
           "ended_after_kill_s": round(ended["t"] - killed_at[0], 3) if killed_at else None,
           "restarted_after_s": round(back_s, 1), "healthy_again": healthy, "next_task": after["status"],
           "next_task_moved": any(e["event"] == "step_done" for e in after["events"]),
           "next_failure": after["failure"]}
    log(f"fault {name}: {row['status']} {row['ended_after_kill_s']} s after the kill ({row['failure']}); "
        f"restarted after {row['restarted_after_s']} s; next task {row['next_task']}")
    return row


def under_load(url: str, headers: dict[str, str], clients: int, log: Any) -> dict[str, Any]:
    """A pour while `clients` concurrent clients poll GET /tasks without pause: the loop's rate and jitter."""
    stop = threading.Event()
    answered = [0]

    async def hammer() -> None:
        limits = httpx.Limits(max_connections=clients, max_keepalive_connections=clients)
        async with httpx.AsyncClient(base_url=url, headers=headers, timeout=30, limits=limits) as client:
            async def one() -> None:
                while not stop.is_set():
                    try:
                        await client.get("/tasks")
                        answered[0] += 1
                    except httpx.HTTPError:
                        await asyncio.sleep(0.01)
            await asyncio.gather(*(one() for _ in range(clients)))

    thread = threading.Thread(target=lambda: asyncio.run(hammer()), daemon=True)
    thread.start()
    time.sleep(2.0)
    try:
        task, seconds = run_task(url, LONG_POUR, headers=headers)
    finally:
        stop.set()
        thread.join(60)
    loop: dict[str, Any] = next((e for e in task["events"] if e["event"] == "loop"), {})
    row = {"clients": clients, "requests_answered": answered[0], "status": task["status"], "failure": task["failure"],
           "seconds": round(seconds, 1), "command_rate_hz": loop.get("command_rate_hz"),
           "jitter_p99_ms": loop.get("jitter_p99_ms"), "scheduling": loop.get("scheduling"),
           "timing": loop.get("timing")}  # where a cycle's time went: the thread's late wake-ups, the driver's calls
    log(f"under load: {row}")
    return row


def run(tasks: int, clients: int, port_offset: int, log: Any = print) -> dict[str, Any]:
    keys = new_keys()
    headers = key_headers(keys)
    with tempfile.TemporaryDirectory(prefix="funcanon-robustness-") as tmp:
        state = Path(tmp)
        services = load(port_offset=port_offset, environ={**os.environ, **keys, "FUNCANON_AUTH": "on",
                                                          "FUNCANON_TASKS_PER_MINUTE": "100000"})
        up(services, state, log=log)
        try:
            url = f"http://127.0.0.1:{next(s for s in services if s.name == 'gateway').ports[0]}"
            quiet = under_load(url, headers, 0, log) if clients else None
            loaded = under_load(url, headers, clients, log) if clients else None
            by_name = {s.name: s for s in services}
            faults = [fault(url, state, by_name[name], headers, log) for name in KILLED]
            mem = memory(url, state, by_name, headers, tasks, log) if tasks else None
        finally:
            down(state, log=lambda _: None)
    return {"memory": mem, "faults": faults, "loop_quiet": quiet, "loop_under_load": loaded}


def markdown(result: dict[str, Any]) -> str:
    lines = [f"# Robustness ({result['date']}, commit {result['commit']})", "", f"`{result['command']}`", ""]
    m = result["memory"]
    if m:
        lines += ["## Gateway memory", "", f"{m['tasks']} finished tasks ('{m['task']}'): RSS {m['rss_before_mb']} MB "
                  f"→ {m['rss_after_mb']} MB ({m['rss_growth_mb']:+} MB); after a kill -9 the supervisor started it "
                  f"again in {m['gateway_back_s']} s and {m['records_read_after_restart']} of {m['tasks']} records "
                  "were read back.", ""]
    lines += ["## A service killed mid-pour", "", "| killed | task | ended after the kill | reason | restarted after "
              "| next task |", "|---|---|---|---|---|---|"]
    for f in result["faults"]:
        moved = "accepted, the arm moved" if f["next_task_moved"] else "did not move"
        lines.append(f"| {f['killed']} | {f['status']} | {f['ended_after_kill_s']} s | {f['failure']} | "
                     f"{f['restarted_after_s']} s | {f['next_task']} ({moved}: {f['next_failure'] or 'ok'}) |")
    lines += ["", "## The control loop while requests hit the gateway", ""]
    for key in ("loop_quiet", "loop_under_load"):
        row = result[key]
        if row:
            who = f"{row['clients']} clients polling GET /tasks at once" if row["clients"] else "no other requests"
            t = row.get("timing") or {}
            lines += [f"- {who}: {row['command_rate_hz']} Hz, jitter p99 {row['jitter_p99_ms']} ms; the loop's thread "
                      f"woke {t.get('woke_late_p99_ms')} ms late at p99, the driver's calls took "
                      f"{t.get('driver_p99_ms')} ms at p99 ({row['requests_answered']} requests answered; the pour "
                      f"{row['status']}; {row['scheduling']})"]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", type=int, default=500, help="finished tasks for the memory figure (0: skip)")
    ap.add_argument("--clients", type=int, default=600, help="concurrent clients during the loaded pour (0: skip)")
    ap.add_argument("--port-offset", type=int, default=13000)
    add_output_options(ap, "robustness")
    args = ap.parse_args()
    result = {"bench": "robustness", "commit": commit(), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
              "command": f"python -m bench.robustness --tasks {args.tasks} --clients {args.clients}",
              "cpus": os.cpu_count(), **run(args.tasks, args.clients, args.port_offset,
                                              log=lambda m: print(m, file=sys.stderr))}
    out = output(args, "robustness")
    (out / "robustness.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "robustness.md").write_text(markdown(result))
    print(markdown(result))


if __name__ == "__main__":
    main()
