"""The shared service skeleton over a real socket: probes, metrics, API key, JSON logs."""

from __future__ import annotations

import json
import logging

import httpx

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
