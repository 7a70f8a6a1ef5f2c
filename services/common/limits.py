"""Request-body limits enforced while the body streams in, not after it is buffered: a size per route and a time
each part of the body has to arrive in."""

from __future__ import annotations

import asyncio
import json
from collections.abc import Mapping
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

DEFAULT_BODY_BYTES = 1_000_000  # a JSON request's; routes that take files say their own


class BodySizeLimit:
    """ASGI middleware: 413 when Content-Length says the body is too large (nothing read), or as soon as a
    streamed body passes the route's limit (`routes`: path -> bytes, else `max_bytes`); 408 when the next part of
    a body does not come within `read_timeout_s` (a half-sent body holds no connection open)."""

    def __init__(self, app: ASGIApp, max_bytes: int = DEFAULT_BODY_BYTES, routes: Mapping[str, int] | None = None,
                 read_timeout_s: float = 30.0) -> None:
        self.app, self.max_bytes, self.routes, self.read_timeout_s = app, max_bytes, dict(routes or {}), read_timeout_s

    def limit(self, path: str) -> int:
        return self.routes.get(path, self.max_bytes)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.limit(scope.get("path", ""))
        headers = dict(scope.get("headers") or [])
        length = headers.get(b"content-length")
        if length is not None and length.isdigit() and int(length) > limit:
            await _refuse(send, 413, _too_large(limit))
            return
        seen = 0
        body_done = started = False
        refusal: tuple[int, str] | None = None

        async def guarded_receive() -> Message:
            nonlocal seen, body_done, refusal
            if refusal is not None:
                return {"type": "http.disconnect"}
            if body_done:  # after the body: the app waits for the client to go (a stream), as long as it takes
                return await receive()
            try:
                message = await asyncio.wait_for(receive(), self.read_timeout_s)
            except TimeoutError:
                refusal = 408, f"the request body did not arrive within {self.read_timeout_s:g} s"
                return {"type": "http.disconnect"}
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                body_done = not message.get("more_body", False)
                if seen > limit:  # stop reading: the app sees a disconnect, the client gets 413
                    refusal = 413, _too_large(limit)
                    return {"type": "http.disconnect"}
            return message

        async def guarded_send(message: Message) -> None:
            nonlocal started
            if refusal is not None:
                if not started:
                    started = True
                    await _refuse(send, *refusal)
                return
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, guarded_receive, guarded_send)
        except Exception:
            if refusal is None:
                raise
        if refusal is not None and not started:
            await _refuse(send, *refusal)


def _too_large(limit: int) -> str:
    return f"the request body is larger than the limit of {limit / 1e6:g} MB"


async def _refuse(send: Send, status: int, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    headers: list[Any] = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                          (b"connection", b"close")]
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})
