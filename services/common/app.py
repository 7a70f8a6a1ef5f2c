"""The FastAPI skeleton every service shares: probes, metrics, keys and roles, JSON logs, error bodies."""

from __future__ import annotations

import inspect
import logging
import time
from collections.abc import Awaitable, Callable, Mapping
from typing import Any

from fastapi import FastAPI, HTTPException, Request
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse, PlainTextResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from services.common.auth import Keys, Role, bearer, refusal
from services.common.limits import BodySizeLimit
from services.common.logging import configure_logging
from services.common.metrics import ServiceMetrics
from services.common.settings import ServiceSettings

ReadinessCheck = Callable[[], bool | Awaitable[bool]]
OPEN_PATHS = frozenset(("/healthz", "/readyz"))  # probes answer without a key
ROLE = "funcanon.role"  # where the middleware leaves the caller's role in the request's scope

log = logging.getLogger("funcanon.http")


def _given_key(scope: Scope) -> str:
    headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers") or []}
    return bearer(headers.get("authorization", "")) or headers.get("x-api-key", "")


def given_key(request: Request) -> str:
    """The key the caller sent ('' for none)."""
    return _given_key(request.scope)


def role(request: Request) -> Role | None:
    """The caller's role, as the key it sent says."""
    return request.scope.get(ROLE)


def require_operator(request: Request, what: str) -> None:
    """403 unless the caller holds the operator key; `what` says what it asked for."""
    if role(request) != "operator":
        raise HTTPException(403, f"{what} needs the operator key (FUNCANON_OPERATOR_KEY); this key is a client's")


class _Observe:
    """Pure ASGI middleware (no per-request task, unlike @app.middleware): keys, metrics, one JSON log line."""

    def __init__(self, app: ASGIApp, name: str, metrics: ServiceMetrics, keys: Keys) -> None:
        self.app, self.name, self.metrics, self.keys = app, name, metrics, keys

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
        scope[ROLE] = self.keys.role(_given_key(scope))
        why = None if path in OPEN_PATHS else refusal(self.keys, scope[ROLE])
        if why is not None:
            headers = {"WWW-Authenticate": "Bearer"} if why[0] == 401 else None
            await JSONResponse({"detail": why[1]}, status_code=why[0], headers=headers)(scope, receive, send_status)
        else:
            await self.app(scope, receive, send_status)
        dt = time.perf_counter() - t0
        route = getattr(scope.get("route"), "path", "unmatched")
        self.metrics.observe(scope.get("method", ""), route, status, dt)
        log.info("request", extra={"method": scope.get("method"), "path": path, "status": status,
                                   "ms": round(dt * 1000, 3)})


SECURITY = {"bearer": {"type": "http", "scheme": "bearer", "description": "the client or the operator key"},
            "apiKey": {"type": "apiKey", "in": "header", "name": "X-API-Key"}}


def _openapi(app: FastAPI) -> dict[str, Any]:
    """FastAPI's schema, with the keys declared: every operation needs one, the probes none."""
    if app.openapi_schema is None:
        schema = get_openapi(title=app.title, version=app.version, routes=app.routes)
        schema.setdefault("components", {})["securitySchemes"] = SECURITY
        schema["security"] = [{"bearer": []}, {"apiKey": []}]
        for path in OPEN_PATHS:
            for op in schema["paths"].get(path, {}).values():
                op["security"] = []
        app.openapi_schema = schema
    return app.openapi_schema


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
    body_limits: Mapping[str, int] | None = None,
) -> FastAPI:
    """A FastAPI app with GET /healthz, /readyz, /metrics, keys on every route but the probes, and JSON logs.

    /readyz is 503 when a required check fails (or the service has no keys), and 200 "degraded" when only
    `optional` ones do. Request bodies are limited while they stream in: 1 MB, or `body_limits[path]` bytes, each
    part within `settings.read_timeout_s`; the key is checked first, so a caller without one sends nothing that is read.
    """
    configure_logging(name, settings.log_level)
    app = FastAPI(title=f"FunCanon {name}", version=version)
    metrics = ServiceMetrics(name)
    app.state.metrics = metrics
    app.state.settings = settings
    keys = app.state.keys = Keys.of(settings)
    keys.announce(name)
    checks = dict(readiness or {})
    if keys.refusing:
        checks["keys"] = lambda: False
    app.add_middleware(BodySizeLimit, routes=body_limits, read_timeout_s=settings.read_timeout_s)
    app.add_middleware(_Observe, name=name, metrics=metrics, keys=keys)  # outermost: the key before the body
    app.openapi = lambda: _openapi(app)  # type: ignore[method-assign]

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
