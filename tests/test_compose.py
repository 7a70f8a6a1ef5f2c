"""docker-compose.yml, checked without a Docker engine: parses, apps import, ports, healthchecks, images."""

from __future__ import annotations

import importlib
import importlib.util
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]


def compose() -> dict[str, Any]:
    data = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    assert isinstance(data, dict) and data["services"]
    return data


def test_every_service_has_a_healthcheck() -> None:
    for name, svc in compose()["services"].items():
        assert svc.get("healthcheck", {}).get("test"), f"{name} has no healthcheck"


def test_host_ports_do_not_collide() -> None:
    seen: dict[str, str] = {}
    for name, svc in compose()["services"].items():
        for mapping in svc.get("ports", []):
            host = str(mapping).split(":")[0]
            assert host not in seen, f"{name} and {seen.get(host)} both publish {host}"
            seen[host] = name


def test_every_command_names_an_importable_app() -> None:
    for name, svc in compose()["services"].items():
        if "build" not in svc:
            continue
        cmd = svc["command"]
        if cmd[0] == "uvicorn":
            module, attr = cmd[1].split(":")
            assert getattr(importlib.import_module(module), attr) is not None
        else:  # `python -m package`: the package has a __main__
            assert cmd[:2] == ["python", "-m"], f"{name}: expected uvicorn or python -m"
            spec = importlib.util.find_spec(cmd[2])
            assert spec is not None, f"{name}: no module {cmd[2]}"
            if spec.submodule_search_locations:  # a package runs its __main__
                assert importlib.util.find_spec(cmd[2] + ".__main__") is not None, f"{name}: no {cmd[2]}.__main__"
        dockerfile = ROOT / svc["build"]["dockerfile"]
        text = dockerfile.read_text()
        assert "FROM ${BASE_IMAGE}" in text, f"{dockerfile} must build on the shared base image"
        assert svc["build"]["args"]["BASE_IMAGE"] == "funcanon-base:latest"


def test_base_image_installs_the_pinned_cpu_build() -> None:
    text = (ROOT / "docker" / "base.Dockerfile").read_text()
    assert "-c constraints.txt" in text and "whl/cpu torch==2.13.0" in text


def test_every_service_gets_the_keys_and_only_the_gateway_and_the_aligner_are_published() -> None:
    """Default-deny in the deployment: each built service is given both keys and FUNCANON_AUTH (on unless set),
    Redis a password, an append-only file and an eviction policy that spares keys without a TTL (the meshes)."""
    services = compose()["services"]
    for name, svc in services.items():
        if "build" in svc:
            env = svc["environment"]
            assert {"FUNCANON_CLIENT_KEY", "FUNCANON_OPERATOR_KEY", "FUNCANON_AUTH"} <= set(env), name
            assert env["FUNCANON_AUTH"] == "${FUNCANON_AUTH:-on}", name
            assert "${FUNCANON_REDIS_PASSWORD" in env["FUNCANON_REDIS_URL"], name
    assert {n for n, svc in services.items() if svc.get("ports")} == {"gateway", "aligner"}
    redis = [str(x) for x in services["redis"]["command"]]
    assert redis[redis.index("--requirepass") + 1] == "${FUNCANON_REDIS_PASSWORD:-}"
    assert redis[redis.index("--appendonly") + 1] == "yes"
    assert redis[redis.index("--maxmemory-policy") + 1] == "volatile-lru"
