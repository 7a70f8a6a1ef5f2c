"""The local stack launcher on a small compose file of its own: each service starts once its dependencies are
healthy, services with none between them start side by side, and a service that dies stops the whole stack."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest
import yaml

from services.stack import KEY_NAMES, StackError, down, ensure_keys, load, status, up

# a "service" that writes a file when it is up (after `delay` seconds) and then sleeps; healthy once the file is there
SERVE = "import pathlib, sys, time; time.sleep(float(sys.argv[2])); pathlib.Path(sys.argv[1]).touch(); time.sleep(600)"
CHECK = "import os, sys; sys.exit(not os.path.exists(sys.argv[1]))"


def compose(tmp_path: Path, services: dict[str, tuple[float, list[str]]]) -> Path:
    """A compose file of toy services: name -> (seconds to come up, or < 0 to exit at once; depends_on)."""
    spec = {}
    for name, (delay, deps) in services.items():
        flag = str(tmp_path / f"{name}.up")
        serve = "import sys; sys.exit(3)" if delay < 0 else SERVE
        spec[name] = {"build": {"context": "."}, "command": ["python", "-c", serve, flag, str(max(delay, 0))],
                      "healthcheck": {"test": ["CMD", "python", "-c", CHECK, flag]},
                      "depends_on": {d: {"condition": "service_healthy"} for d in deps}}
    path = tmp_path / "docker-compose.yml"
    path.write_text(yaml.safe_dump({"services": spec}))
    return path


def test_services_start_once_their_dependencies_are_healthy_and_side_by_side(tmp_path: Path) -> None:
    path = compose(tmp_path, {"base": (0.5, []), "a": (2.0, ["base"]), "b": (2.0, ["base"]), "top": (0.0, ["a", "b"])})
    state = tmp_path / "state"
    healthy_at: dict[str, float] = {}
    t0 = time.monotonic()
    try:
        up(load(path), state, timeout_s=60, log=lambda line: healthy_at.setdefault(line.split(":")[0],
                                                                                   time.monotonic() - t0))
        assert all(all(alive) for alive in (s["alive"] for s in status(state)["services"].values()))
        up_at = {n: os.path.getmtime(tmp_path / f"{n}.up") for n in ("base", "a", "b", "top")}
    finally:
        down(state, log=lambda _: None)
    assert up_at["base"] < min(up_at["a"], up_at["b"]) and max(up_at["a"], up_at["b"]) <= up_at["top"]
    assert abs(up_at["a"] - up_at["b"]) < 1.5  # a and b came up together, not one after the other (2 s each)
    assert [*healthy_at][::3] == ["base", "top"]
    assert not status(state)["running"]


def test_a_service_that_exits_stops_the_stack_and_says_which(tmp_path: Path) -> None:
    path = compose(tmp_path, {"base": (0.0, []), "broken": (-1, ["base"]), "slow": (30.0, ["base"])})
    state = tmp_path / "state"
    with pytest.raises(StackError, match="broken exited"):
        up(load(path), state, timeout_s=60, log=lambda _: None)
    assert not status(state)["running"]
    assert not running(str(tmp_path / "slow.up")) and not running(str(tmp_path / "base.up"))  # none left behind


def running(needle: str) -> bool:
    """Whether a live process has `needle` on its command line."""
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and needle in (proc / "cmdline").read_bytes().decode(errors="replace"):
                return "Z" not in (proc / "stat").read_text().split(")")[-1].split()[0]  # a zombie is gone
        except OSError:
            continue
    return False


def test_a_service_that_dies_is_restarted_with_a_backoff_and_counted(tmp_path: Path) -> None:
    """compose's `restart: unless-stopped`: the supervisor `up` leaves starts a killed process again (1 s, then 2 s
    for one that dies again soon), `status` counts it; `down` stops the supervisor first, so nothing comes back."""
    path = compose(tmp_path, {"base": (0.0, []), "worker": (0.0, ["base"])})
    state = tmp_path / "state"
    try:
        up(load(path), state, timeout_s=60, log=lambda _: None)
        assert status(state)["supervised"] and running(f"supervise\x00{state}")  # (argv is NUL-separated)
        for restarts in (1, 2):
            pid = status(state)["services"]["worker"]["pids"][0]
            os.kill(pid, signal.SIGKILL)
            t0 = time.monotonic()
            while status(state)["services"]["worker"]["restarts"] < restarts:
                assert time.monotonic() - t0 < 10, (state / "supervisor.log").read_text()
                time.sleep(0.1)
            waited = time.monotonic() - t0
            assert waited >= 0.9 * restarts and all(status(state)["services"]["worker"]["alive"])  # 1 s, then 2 s
        assert status(state)["services"]["base"]["restarts"] == 0
        assert "env" not in str(status(state))  # the keys stay in stack.json (mode 0600)
        assert (state / "stack.json").stat().st_mode & 0o777 == 0o600
    finally:
        down(state, log=lambda _: None)
    time.sleep(1.5)
    assert not running(str(tmp_path / "worker.up")) and not running(f"supervise\x00{state}")


def test_the_keys_are_made_once_kept_to_their_owner_and_the_environment_s_win(tmp_path: Path) -> None:
    path = tmp_path / "keys.env"
    first, made = ensure_keys({}, path)
    assert made and path.stat().st_mode & 0o777 == 0o600
    assert all(len(first[n]) == 48 for n in KEY_NAMES) and len({first[n] for n in KEY_NAMES}) == 3
    again, made = ensure_keys({}, path)
    assert not made and all(again[n] == first[n] for n in KEY_NAMES)  # the same stack, the same keys
    mine, made = ensure_keys({"FUNCANON_CLIENT_KEY": "given"}, path)
    assert not made and mine["FUNCANON_CLIENT_KEY"] == "given" and mine["FUNCANON_OPERATOR_KEY"] == first[
        "FUNCANON_OPERATOR_KEY"]
    services = load(environ=mine)  # the compose file's services get them
    assert all(s.env["FUNCANON_CLIENT_KEY"] == "given" for s in services if not s.image_only)
    redis = next(s for s in services if s.image_only)
    assert redis.command[redis.command.index("--requirepass") + 1] == first["FUNCANON_REDIS_PASSWORD"]
