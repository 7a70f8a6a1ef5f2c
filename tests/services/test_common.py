"""The shared service skeleton over a real socket: probes, metrics, body limits and read timeouts, JSON logs
(keys and roles: test_auth.py)."""

from __future__ import annotations

import json
import logging
import socket
import time

import httpx
from fastapi import Request
from pydantic import SecretStr

from services.common.app import create_service_app
from services.common.logging import JsonFormatter
from services.common.settings import ServiceSettings
from tests.servers import serve


def test_probes_and_metrics() -> None:
    app = create_service_app("probe", ServiceSettings(), readiness={"up": lambda: True})
    with serve(app) as url:
        assert httpx.get(url + "/healthz").json() == {"status": "ok", "service": "probe"}
        assert httpx.get(url + "/readyz").json() == {"status": "ok", "checks": {"up": True}}
        text = httpx.get(url + "/metrics").text
        assert 'funcanon_http_requests_total{method="GET",route="/readyz",service="probe",status="200"} 1.0' in text
        assert 'funcanon_http_request_seconds_bucket{le="0.001",route="/healthz",service="probe"}' in text


def test_readyz_is_503_when_a_dependency_fails() -> None:
    def broken() -> bool:
        raise ConnectionError("down")

    async def fine() -> bool:
        return True

    app = create_service_app("probe", ServiceSettings(), readiness={"db": broken, "cache": fine})
    with serve(app) as url:
        r = httpx.get(url + "/readyz")
        assert r.status_code == 503 and r.json()["checks"] == {"db": False, "cache": True}


def test_settings_come_from_the_environment(monkeypatch: object) -> None:
    import pytest

    mp = pytest.MonkeyPatch()
    mp.setenv("FUNCANON_PORT", "9999")
    mp.setenv("FUNCANON_CLIENT_KEY", "k")
    try:
        s = ServiceSettings()
        assert s.port == 9999 and s.client_key is not None and s.client_key.get_secret_value() == "k"
    finally:
        mp.undo()


def test_json_log_line() -> None:
    record = logging.LogRecord("funcanon.http", logging.INFO, __file__, 1, "request", None, None)
    record.status = 200
    line = json.loads(JsonFormatter("probe").format(record))
    assert line["msg"] == "request" and line["status"] == 200 and line["service"] == "probe"
    assert line["level"] == "info" and line["ts"].endswith("Z")


def _raw(url: str, request: bytes, wait_s: float = 10) -> tuple[bytes, float]:
    """Send `request` as it is on a socket; the reply's first bytes and the seconds they took."""
    host, port = url.removeprefix("http://").split(":")
    t0 = time.monotonic()
    with socket.create_connection((host, int(port)), timeout=wait_s) as sock:
        sock.sendall(request)
        reply = b""
        while b"\r\n\r\n" not in reply:
            part = sock.recv(4096)
            if not part:
                break
            reply += part
    return reply, time.monotonic() - t0


def test_every_service_limits_bodies_per_route_and_a_half_sent_body_times_out() -> None:
    """1 MB for a JSON body unless the route says more; a body that stops half-way is a 408 after the read timeout,
    not a connection held open; a caller without a key is refused before its body is read."""
    app = create_service_app("probe", ServiceSettings(read_timeout_s=0.5), body_limits={"/big": 3_000_000})

    @app.post("/small")
    async def small(request: Request) -> dict[str, int]:
        return {"n": len(await request.body())}

    @app.post("/big")
    async def big(request: Request) -> dict[str, int]:
        return {"n": len(await request.body())}

    with serve(app) as url:
        r = httpx.post(url + "/small", content=b"x" * 1_500_000)
        assert r.status_code == 413 and "limit of 1 MB" in r.json()["detail"]
        assert httpx.post(url + "/big", content=b"x" * 1_500_000).json() == {"n": 1_500_000}
        assert httpx.post(url + "/big", content=b"x" * 3_500_000).status_code == 413
        reply, took = _raw(url, b"POST /small HTTP/1.1\r\nHost: x\r\nContent-Length: 100\r\n\r\n" + b"x" * 10)
        assert reply.startswith(b"HTTP/1.1 408") and 0.4 < took < 5, reply[:200]
        assert httpx.get(url + "/healthz").status_code == 200  # and the service goes on
    keyed = create_service_app("probe", ServiceSettings(client_key=SecretStr("k"), auth="on", read_timeout_s=5))

    @keyed.post("/small")
    async def keyed_small(request: Request) -> dict[str, int]:
        return {"n": len(await request.body())}

    with serve(keyed) as url:  # no key: 401 at once, the half-sent body never waited for
        reply, took = _raw(url, b"POST /small HTTP/1.1\r\nHost: x\r\nContent-Length: 100\r\n\r\n" + b"x" * 10)
        assert reply.startswith(b"HTTP/1.1 401") and took < 2, reply[:200]
