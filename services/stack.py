"""`funcanon stack up|down|status`: the compose file's services as local processes, for a machine without Docker.
Everything comes from docker-compose.yml itself: each service's command, environment (with `${VAR:-default}`
expanded and compose hostnames pointed at loopback), ports, healthcheck and start order (`depends_on`).
Redis, the one image-only service, runs as a local redis-server (or the one already answering is used)."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from services.common.processes import ROOT, redis_ping

COMPOSE = ROOT / "docker-compose.yml"
STATE = ROOT / ".funcanon" / "stack"


class StackError(RuntimeError):
    """The stack could not start or stop; the message says which service and why."""


@dataclass
class Service:
    name: str
    command: list[str]
    env: dict[str, str]
    ports: list[int]
    healthcheck: list[str]
    depends_on: list[str]
    image_only: bool
    replicas: int = 1


def _expand(value: str, environ: dict[str, str]) -> str:
    """Compose's `${VAR}` and `${VAR:-default}`."""
    return re.sub(r"\$\{(\w+)(?::-([^}]*))?\}", lambda m: environ.get(m.group(1)) or (m.group(2) or ""), value)


def load(path: Path = COMPOSE, port_offset: int = 0, scale: dict[str, int] | None = None,
         environ: dict[str, str] | None = None) -> list[Service]:
    """The compose file's services in start order, made local: hostnames -> 127.0.0.1, ports + `port_offset`."""
    environ = dict(os.environ if environ is None else environ)
    data = yaml.safe_load(path.read_text())
    names = list(data["services"])
    ports = {int(str(m).split(":")[-1]) for svc in data["services"].values() for m in svc.get("ports", [])}

    def local(text: str) -> str:
        for name in names:
            text = re.sub(rf"(?<![\w-]){re.escape(name)}:(\d+)", r"127.0.0.1:\1", text)
        if port_offset:
            text = re.sub(r"(?<![\w.])(\d{4,5})(?!\d)",
                          lambda m: str(int(m.group(1)) + port_offset) if int(m.group(1)) in ports else m.group(1),
                          text)
        return text

    services = {}
    for name, svc in data["services"].items():
        env = {k: local(_expand(str(v), environ)) for k, v in (svc.get("environment") or {}).items()}
        env["FUNCANON_HOST"] = "127.0.0.1"
        test = [local(str(x)) for x in svc.get("healthcheck", {}).get("test", [])]
        command = [local(_expand(str(x), environ)).replace("0.0.0.0", "127.0.0.1") for x in svc.get("command", [])]
        services[name] = Service(name, command, env, [int(str(m).split(":")[-1]) + port_offset
                                                       for m in svc.get("ports", [])],
                                 test[1:] if test[:1] == ["CMD"] else test, list(svc.get("depends_on") or {}),
                                 "build" not in svc, (scale or {}).get(name, 1))
    order: list[Service] = []

    def visit(name: str, seen: tuple[str, ...] = ()) -> None:
        if name in seen:
            raise StackError(f"depends_on has a cycle through {name}")
        if any(s.name == name for s in order):
            return
        for dep in services[name].depends_on:
            visit(dep, (*seen, name))
        order.append(services[name])

    for name in services:
        visit(name)
    return order


def _python(argv: list[str]) -> list[str]:
    """Compose runs `python` and `uvicorn` of the image; here, this interpreter's."""
    if argv[:1] == ["python"]:
        return [sys.executable, *argv[1:]]
    if argv[:1] == ["uvicorn"]:
        return [sys.executable, "-m", "uvicorn", *argv[1:]]
    return argv


def _healthy(svc: Service, env: dict[str, str]) -> bool:
    if svc.image_only:  # redis: its healthcheck is redis-cli ping
        return redis_ping(f"redis://127.0.0.1:{svc.ports[0]}/0")
    try:
        return subprocess.run(_python(svc.healthcheck), env={**os.environ, **env}, capture_output=True,
                              timeout=10).returncode == 0
    except subprocess.TimeoutExpired:
        return False


def _replica_env(svc: Service, k: int, state: Path) -> tuple[dict[str, str], Service]:
    """Per-replica files (a worker's heartbeat) live in the state folder, and its healthcheck reads that one."""
    env, check = dict(svc.env), list(svc.healthcheck)
    for key, value in svc.env.items():
        if key.endswith("_FILE") and value.startswith("/tmp/"):
            mine = str(state / f"{svc.name}-{k}-{Path(value).name}")
            env[key] = mine
            check = [c.replace(value, mine) for c in check]
    return env, Service(svc.name, svc.command, env, svc.ports, check, svc.depends_on, svc.image_only)


def _start(svc: Service, state: Path, record: dict[str, Any]) -> list[tuple[Service, dict[str, str]]]:
    """Launch one service's processes (Redis only when none answers); returns the healthchecks to wait for."""
    if svc.image_only:
        if not redis_ping(f"redis://127.0.0.1:{svc.ports[0]}/0"):
            binary = shutil.which(svc.command[0] if svc.command else "redis-server")
            if binary is None:
                raise StackError(f"{svc.name}: {svc.command[0]} is not installed (scripts/ensure-redis.sh)")
            with open(record["log"], "ab") as out:
                p = subprocess.Popen([binary, *svc.command[1:], "--bind", "127.0.0.1", "--port", str(svc.ports[0])],
                                     stdout=out, stderr=subprocess.STDOUT)
            record["pids"].append(p.pid)
        return [(svc, svc.env)]
    checks = []
    for k in range(svc.replicas):
        env, check = _replica_env(svc, k, state)
        with open(state / f"{svc.name}-{k}.log" if svc.replicas > 1 else record["log"], "ab") as out:
            p = subprocess.Popen(_python(svc.command), env={**os.environ, **env}, cwd=ROOT, stdout=out,
                                 stderr=subprocess.STDOUT, start_new_session=True)
        record["pids"].append(p.pid)
        checks.append((check, env))
    return checks


def up(services: list[Service], state: Path = STATE, timeout_s: float = 180.0,
       log: Callable[[str], None] = print) -> dict[str, Any]:
    """Start every service as soon as its dependencies are healthy (compose's `condition: service_healthy`), so
    services with none between them start side by side; returns the state written to `state/stack.json`. A
    service that exits or stays unhealthy for `timeout_s` stops the stack and raises StackError."""
    state.mkdir(parents=True, exist_ok=True)
    started: dict[str, Any] = {"services": {}}
    waiting: dict[str, tuple[list[tuple[Service, dict[str, str]]], float]] = {}  # name -> checks left, deadline
    healthy: set[str] = set()
    try:
        while len(healthy) < len(services):
            ready = [svc for svc in services
                     if svc.name not in started["services"] and all(d in healthy for d in svc.depends_on)]
            if not ready and not waiting:
                missing = {d for svc in services for d in svc.depends_on} - {svc.name for svc in services}
                raise StackError(f"depends_on names services that are not in the stack: {', '.join(sorted(missing))}")
            for svc in ready:
                record: dict[str, Any] = {"pids": [], "ports": svc.ports, "log": str(state / f"{svc.name}.log")}
                started["services"][svc.name] = record
                checks = _start(svc, state, record)
                (state / "stack.json").write_text(json.dumps(started, indent=1))  # `down` can stop it from now
                waiting[svc.name] = (checks, time.monotonic() + timeout_s)
            for name, (checks, deadline) in list(waiting.items()):
                record = started["services"][name]
                checks = [(check, env) for check, env in checks if not _healthy(check, env)]
                if not checks:
                    del waiting[name]
                    healthy.add(name)
                    log(f"{name}: healthy (ports {', '.join(map(str, record['ports'])) or 'none'}, "
                        f"pids {record['pids']})")
                    continue
                dead = [pid for pid in record["pids"] if not _alive(pid)]
                if dead or time.monotonic() > deadline:
                    why = "exited" if dead else f"is not healthy after {timeout_s:.0f} s"
                    raise StackError(f"{name} {why}: see {record['log']}")
                waiting[name] = (checks, deadline)
            if waiting:
                time.sleep(0.5)  # each healthcheck is a process of its own: no faster than compose needs
    except BaseException:
        down(state, log=lambda _: None)
        raise
    return started


def _alive(pid: int) -> bool:
    try:
        waited, _ = os.waitpid(pid, os.WNOHANG)
        if waited == pid:
            return False
    except ChildProcessError:
        pass
    try:
        os.kill(pid, 0)
        return True
    except ProcessLookupError:
        return False


def down(state: Path = STATE, log: Callable[[str], None] = print, grace_s: float = 10.0) -> list[str]:
    """Stop what `up` started, last first: SIGTERM, then SIGKILL after `grace_s`."""
    path = state / "stack.json"
    if not path.exists():
        return []
    started = json.loads(path.read_text())["services"]
    stopped = []
    for name in reversed(list(started)):
        pids = [pid for pid in started[name]["pids"] if _alive(pid)]
        for pid in pids:
            os.kill(pid, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        while any(_alive(pid) for pid in pids) and time.monotonic() < deadline:
            time.sleep(0.1)
        for pid in pids:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
        stopped.append(name)
        log(f"{name}: stopped")
    path.unlink()
    return stopped


def status(state: Path = STATE) -> dict[str, Any]:
    """Each started service: its pids and whether they are alive."""
    path = state / "stack.json"
    if not path.exists():
        return {"running": False, "services": {}}
    started = json.loads(path.read_text())["services"]
    return {"running": True, "services": {n: {**r, "alive": [_alive(p) for p in r["pids"]]}
                                          for n, r in started.items()}}
