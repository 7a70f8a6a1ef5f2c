"""`funcanon stack up|down|status`: the compose file's services as local processes, for a machine without Docker.
Everything comes from docker-compose.yml itself: each service's command, environment (with `${VAR:-default}`
expanded and compose hostnames pointed at loopback), ports, healthcheck and start order (`depends_on`).
Redis, the one image-only service, runs as a local redis-server with the file's options (or the one already
answering with the stack's password is used). The keys every service asks for come from the environment or
`.funcanon/keys.env`, made there (mode 0600) the first time."""

from __future__ import annotations

import json
import os
import re
import secrets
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
from dotenv import dotenv_values

from services.common.processes import ROOT, redis_ping

COMPOSE = ROOT / "docker-compose.yml"
STATE = ROOT / ".funcanon" / "stack"
KEYS = ROOT / ".funcanon" / "keys.env"
KEY_NAMES = ("FUNCANON_CLIENT_KEY", "FUNCANON_OPERATOR_KEY", "FUNCANON_REDIS_PASSWORD")


class StackError(RuntimeError):
    """The stack could not start or stop; the message says which service and why."""


def write_private(path: Path, text: str) -> None:
    """`text` to `path` atomically, readable by its owner only (keys, and environments that hold them)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as out:
        out.write(text)
    os.replace(tmp, path)


def new_keys() -> dict[str, str]:
    """A new set of the stack's keys (for a stack that keeps none, like a benchmark's)."""
    return {name: secrets.token_hex(24) for name in KEY_NAMES}


def ensure_keys(environ: dict[str, str], path: Path = KEYS) -> tuple[dict[str, str], bool]:
    """The environment with the stack's keys (the client's, the operator's, Redis's password): those it has, else
    those of `path`, else new ones written there (mode 0600). Returns it and whether `path` was written."""
    saved = {k: v for k, v in dotenv_values(path).items() if v} if path.exists() else {}
    fresh = new_keys()
    keys = {name: environ.get(name) or saved.get(name) or fresh[name] for name in KEY_NAMES}
    made = any(keys[n] != saved.get(n) for n in KEY_NAMES if not environ.get(n))
    if made:
        write_private(path, "# the FunCanon stack's keys, made by `funcanon stack up`: keep this file to yourself\n"
                      + "".join(f"{n}={keys[n]}\n" for n in KEY_NAMES))
    return {**environ, **keys}, made


def _redis_password(command: list[str]) -> str:
    return command[command.index("--requirepass") + 1] if "--requirepass" in command[:-1] else ""


def redis_url(svc: Service) -> str:
    """The URL of the stack's Redis (image-only service `svc`), with its password."""
    password = _redis_password(svc.command)
    return f"redis://{':' + password + '@' if password else ''}127.0.0.1:{svc.ports[0]}/0"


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
    ports = {int(str(m).split(":")[-1]) for svc in data["services"].values() for m in _ports(svc)}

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
        # the file's text made local first, then the environment's values put in (a key is never rewritten)
        env = {k: _expand(local(str(v)), environ) for k, v in (svc.get("environment") or {}).items()}
        env["FUNCANON_HOST"] = "127.0.0.1"
        test = [local(str(x)) for x in svc.get("healthcheck", {}).get("test", [])]
        command = [_expand(local(str(x)), environ).replace("0.0.0.0", "127.0.0.1") for x in svc.get("command", [])]
        services[name] = Service(name, command, env, [int(str(m).split(":")[-1]) + port_offset
                                                       for m in _ports(svc)],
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


def _ports(svc: dict[str, Any]) -> list[Any]:
    """A service's ports: those published, then those only its network reaches (`expose`)."""
    return [*svc.get("ports", []), *svc.get("expose", [])]


def _python(argv: list[str]) -> list[str]:
    """Compose runs `python` and `uvicorn` of the image; here, this interpreter's."""
    if argv[:1] == ["python"]:
        return [sys.executable, *argv[1:]]
    if argv[:1] == ["uvicorn"]:
        return [sys.executable, "-m", "uvicorn", *argv[1:]]
    return argv


def _healthy(svc: Service, env: dict[str, str]) -> bool:
    if svc.image_only:  # redis: its healthcheck is redis-cli ping
        return redis_ping(redis_url(svc))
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
        port = svc.ports[0]
        if not redis_ping(redis_url(svc)):
            if _redis_password(svc.command) and redis_ping(f"redis://127.0.0.1:{port}/0"):
                raise StackError(f"{svc.name}: a Redis without a password already answers on port {port}: stop it, "
                                 "or start the stack with --port-offset")
            binary = shutil.which(svc.command[0] if svc.command else "redis-server")
            if binary is None:
                raise StackError(f"{svc.name}: {svc.command[0]} is not installed (scripts/ensure-redis.sh)")
            # its append-only file in the stack's state folder
            _launch(record, [binary, *svc.command[1:], "--bind", "127.0.0.1", "--port", str(port), "--dir",
                             str(state)], {}, record["log"])
        return [(svc, svc.env)]
    checks = []
    for k in range(svc.replicas):
        env, check = _replica_env(svc, k, state)
        _launch(record, _python(svc.command), env, str(state / f"{svc.name}-{k}.log") if svc.replicas > 1
                else record["log"])
        checks.append((check, env))
    return checks


def _spawn(argv: list[str], env: dict[str, str], log: str) -> int:
    with open(log, "ab") as out:
        return subprocess.Popen(argv, env={**os.environ, **env}, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True).pid


def _launch(record: dict[str, Any], argv: list[str], env: dict[str, str], log: str) -> None:
    """Start one process of a service, and record how (the supervisor starts it the same way again)."""
    pid = _spawn(argv, env, log)
    record["pids"].append(pid)
    record["procs"].append({"argv": argv, "env": env, "log": log, "pid": pid, "started": time.time(),
                            "restarts": 0})


def up(services: list[Service], state: Path = STATE, timeout_s: float = 180.0,
       log: Callable[[str], None] = print, supervise: bool = True) -> dict[str, Any]:
    """Start every service as soon as its dependencies are healthy (compose's `condition: service_healthy`), so
    services with none between them start side by side; returns the state written to `state/stack.json`. A
    service that exits or stays unhealthy for `timeout_s` stops the stack and raises StackError. Once all are up,
    a supervisor process restarts any that dies (`supervise`; compose's `restart: unless-stopped`)."""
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
                record: dict[str, Any] = {"pids": [], "procs": [], "ports": svc.ports,
                                          "log": str(state / f"{svc.name}.log")}
                started["services"][svc.name] = record
                checks = _start(svc, state, record)
                _write(state / "stack.json", started)  # `down` can stop it from now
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
        if supervise:
            started["supervisor"] = _spawn([sys.executable, "-m", "services.stack", "supervise", str(state)], {},
                                           str(state / "supervisor.log"))
            _write(state / "stack.json", started)
    except BaseException:
        down(state, log=lambda _: None)
        raise
    return started


def wait_healthy(svc: Service, state: Path, timeout_s: float = 120.0) -> bool:
    """Whether every replica of `svc` passes its healthcheck within `timeout_s` (after the supervisor started it
    again, say)."""
    checks = [(svc, svc.env)] if svc.image_only else \
        [(check, env) for env, check in (_replica_env(svc, k, state) for k in range(svc.replicas))]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if all(_healthy(check, env) for check, env in checks):
            return True
        time.sleep(0.5)
    return False


STABLE_S = 60.0  # a process that ran this long before it died is restarted after the first backoff again
MAX_BACKOFF_S = 30.0


def _write(path: Path, started: dict[str, Any]) -> None:
    """stack.json (it holds the services' environments: their keys)."""
    write_private(path, json.dumps(started, indent=1))


def supervise(state: Path, poll_s: float = 0.5, log: Callable[[str], None] = print) -> None:
    """Restart each process of the stack that dies, after a backoff of 1 s that doubles with every death within
    STABLE_S of its start (at most MAX_BACKOFF_S), until `down` stops the stack; the restarts are counted in
    stack.json."""
    path = state / "stack.json"
    while path.exists():
        started = json.loads(path.read_text())
        changed, now = False, time.time()
        for name, record in started["services"].items():
            for k, proc in enumerate(record.get("procs", [])):
                if _alive(proc["pid"]):
                    continue
                if "retry_at" not in proc:  # just found dead: wait out the backoff
                    quick = now - proc["started"] < STABLE_S
                    proc["failures"] = proc.get("failures", 0) + 1 if quick else 1
                    proc["retry_at"] = now + min(MAX_BACKOFF_S, 2.0 ** (proc["failures"] - 1))
                    log(f"{name}: pid {proc['pid']} died; restarting in {proc['retry_at'] - now:.0f} s")
                    changed = True
                elif now >= proc["retry_at"]:
                    del proc["retry_at"]
                    proc.update(pid=_spawn(proc["argv"], proc["env"], proc["log"]), started=now,
                                restarts=proc["restarts"] + 1)
                    record["pids"][k] = proc["pid"]
                    log(f"{name}: restarted as pid {proc['pid']} ({proc['restarts']} restarts)")
                    changed = True
        if changed and path.exists():
            _write(path, started)
        time.sleep(poll_s)


def _alive(pid: int) -> bool:
    try:
        waited, _ = os.waitpid(pid, os.WNOHANG)
        if waited == pid:
            return False
    except ChildProcessError:
        pass
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a process that died while its parent lives on is a zombie, which os.kill still finds
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def down(state: Path = STATE, log: Callable[[str], None] = print, grace_s: float = 10.0) -> list[str]:
    """Stop what `up` started, last first: SIGTERM, then SIGKILL after `grace_s`."""
    path = state / "stack.json"
    if not path.exists():
        return []
    supervisor = json.loads(path.read_text()).get("supervisor")
    if supervisor is not None:  # first, so that it restarts nothing being stopped
        _stop([supervisor], grace_s)
    started = json.loads(path.read_text())["services"]
    stopped = []
    for name in reversed(list(started)):
        _stop(started[name]["pids"], grace_s)
        stopped.append(name)
        log(f"{name}: stopped")
    path.unlink()
    return stopped


def _stop(pids: list[int], grace_s: float) -> None:
    """SIGTERM, then SIGKILL for those still alive after `grace_s`."""
    pids = [pid for pid in pids if _alive(pid)]
    for pid in pids:
        os.kill(pid, signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    while any(_alive(pid) for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    for pid in pids:
        if _alive(pid):
            os.kill(pid, signal.SIGKILL)


def status(state: Path = STATE) -> dict[str, Any]:
    """Each started service: its pids, whether they are alive and how often the supervisor restarted them (not
    their environments, which hold the keys)."""
    path = state / "stack.json"
    if not path.exists():
        return {"running": False, "services": {}}
    data = json.loads(path.read_text())
    supervisor = data.get("supervisor")
    return {"running": True, "supervised": supervisor is not None and _alive(supervisor),
            "services": {n: {"pids": r["pids"], "ports": r["ports"], "log": r["log"],
                             "restarts": sum(p["restarts"] for p in r.get("procs", [])),
                             "alive": [_alive(p) for p in r["pids"]]} for n, r in data["services"].items()}}


if __name__ == "__main__":  # `python -m services.stack supervise STATE`: what `up` leaves running
    if sys.argv[1:2] == ["supervise"] and len(sys.argv) == 3:
        supervise(Path(sys.argv[2]))
    else:
        raise SystemExit("usage: python -m services.stack supervise STATE_DIR")
