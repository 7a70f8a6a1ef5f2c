"""The FastAPI skeleton every service shares: probes, metrics, API-key auth, JSON logs, error bodies."""

from __future__ import annotations

import inspect
import logging
import secrets
import time
from collections.abc import Awaitable, Callable, Mapping

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, PlainTextResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from services.common.logging import configure_logging
from services.common.metrics import ServiceMetrics
from services.common.settings import ServiceSettings

ReadinessCheck = Callable[[], bool | Awaitable[bool]]
OPEN_PATHS = frozenset(("/healthz", "/readyz"))  # probes answer without the API key

log = logging.getLogger("funcanon.http")


def _given_key(scope: Scope) -> str:
    headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers") or []}
    auth = headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        return auth[7:].strip()
    return headers.get("x-api-key", "")


class _Observe:
    """Pure ASGI middleware (no per-request task, unlike @app.middleware): API key, metrics, one JSON log line."""

    def __init__(self, app: ASGIApp, name: str, metrics: ServiceMetrics, key: str | None) -> None:
        self.app, self.name, self.metrics, self.key = app, name, metrics, key

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        t0 = time.perf_counter()
        status = 500

        async def send_status(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        path = scope.get("path", "")
        if self.key and path not in OPEN_PATHS and not secrets.compare_digest(_given_key(scope), self.key):
            await JSONResponse({"detail": "missing or wrong API key"}, status_code=401)(scope, receive, send_status)
        else:
            await self.app(scope, receive, send_status)
        dt = time.perf_counter() - t0
        route = getattr(scope.get("route"), "path", "unmatched")
        self.metrics.observe(scope.get("method", ""), route, status, dt)
        log.info("request", extra={"method": scope.get("method"), "path": path, "status": status,
                                   "ms": round(dt * 1000, 3)})


def validation_message(exc: RequestValidationError) -> str:
    """One readable line from pydantic's errors: 'body.instruction: String should have at most 2000 characters'."""
    parts = []
    for err in exc.errors():
        loc = ".".join(str(x) for x in err.get("loc", ()) if x != "body") or "body"
        parts.append(f"{loc}: {err.get('msg', 'invalid')}")
    return "; ".join(parts) or "invalid request"


def create_service_app(
    name: str,
    settings: ServiceSettings,
    readiness: Mapping[str, ReadinessCheck] | None = None,
    version: str = "0.1.0",
    optional: frozenset[str] = frozenset(),
) -> FastAPI:
    """A FastAPI app with GET /healthz, /readyz, /metrics, auth when FUNCANON_API_KEY is set, and JSON logs.

    /readyz is 503 when a required check fails, and 200 "degraded" when only `optional` ones do.
    """
    configure_logging(name, settings.log_level)
    app = FastAPI(title=f"FunCanon {name}", version=version)
    metrics = ServiceMetrics(name)
    app.state.metrics = metrics
    app.state.settings = settings
    checks = dict(readiness or {})
    key = settings.api_key.get_secret_value() if settings.api_key else None

    app.add_middleware(_Observe, name=name, metrics=metrics, key=key)

    @app.exception_handler(RequestValidationError)
    async def _invalid(_: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse({"detail": validation_message(exc)}, status_code=422)

    @app.get("/healthz", tags=["probes"])
    async def healthz() -> dict[str, str]:
        """Alive."""
        return {"status": "ok", "service": name}

    @app.get("/readyz", tags=["probes"])
    async def readyz() -> JSONResponse:
        """Ready when every dependency answers."""
        results: dict[str, bool] = {}
        for check_name, check in checks.items():
            try:
                out = check()
                results[check_name] = bool(await out) if inspect.isawaitable(out) else bool(out)
            except Exception:
                results[check_name] = False
        required_ok = all(v for k, v in results.items() if k not in optional)
        status = "ok" if all(results.values()) else ("degraded" if required_ok else "unavailable")
        return JSONResponse({"status": status, "checks": results}, status_code=200 if required_ok else 503)

    @app.get("/metrics", tags=["probes"], response_class=PlainTextResponse)
    async def metrics_endpoint() -> Response:
        """Prometheus exposition."""
        return Response(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)

    return app
