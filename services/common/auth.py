"""Who may call a service: a client key (decompose, align, transfer, predict, sim tasks) and an operator key (all of
that, plus what moves a real robot or clears its e-stop). HTTP reads `Authorization: Bearer …` or `X-API-Key`,
gRPC the `authorization` metadata; keys are compared in constant time. A service with no key refuses everything
but its probes, unless FUNCANON_AUTH=off (a developer's machine)."""

from __future__ import annotations

import collections
import logging
import secrets
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Literal

import grpc
from pydantic import SecretStr

from services.common.settings import ServiceSettings

Role = Literal["client", "operator"]
OPEN_GRPC = ("/grpc.health.v1.Health/",)  # health checking answers without a key; reflection does not
NO_KEYS = ("this service has no keys: set FUNCANON_CLIENT_KEY and FUNCANON_OPERATOR_KEY (`funcanon stack up` "
           "makes both), or FUNCANON_AUTH=off on a developer's machine")

log = logging.getLogger("funcanon.auth")


@dataclass(frozen=True)
class Keys:
    """A service's keys and whether it checks them at all."""

    client: str | None = None
    operator: str | None = None
    enabled: bool = True

    @classmethod
    def of(cls, settings: ServiceSettings) -> Keys:
        """From a ServiceSettings (its SecretStr keys and `auth`)."""
        def secret(v: SecretStr | None) -> str | None:
            return (v.get_secret_value() or None) if v is not None else None
        return cls(secret(settings.client_key), secret(settings.operator_key), settings.auth == "on")

    @property
    def refusing(self) -> bool:
        """Default-deny: auth is on and there is no key to let anyone in."""
        return self.enabled and not (self.client or self.operator)

    def role(self, given: str) -> Role | None:
        """The caller's role for the key it gave (None: no or a wrong key). Every key is compared, whichever
        matches, so the time taken says nothing about which one was close."""
        if not self.enabled:
            return "operator"
        given_b = given.encode()
        is_operator = bool(self.operator) and secrets.compare_digest(given_b, (self.operator or "").encode())
        is_client = bool(self.client) and secrets.compare_digest(given_b, (self.client or "").encode())
        return "operator" if is_operator else "client" if is_client else None

    def outgoing(self) -> str | None:
        """The key this service sends on its own calls to the others: the least that serves (the client's)."""
        return (self.client or self.operator) if self.enabled else None

    def announce(self, service: str) -> None:
        """Say in the log how the service treats callers: open (a warning), or closed for want of keys (an
        error)."""
        if not self.enabled:
            log.warning("%s: FUNCANON_AUTH=off: every caller is an operator, with no key (a developer's machine "
                        "only)", service)
        elif self.refusing:
            log.error("%s: %s; refusing every request but the probes", service, NO_KEYS)


def bearer(value: str) -> str:
    """The key of an `Authorization: Bearer KEY` value ('' if it is not one)."""
    return value[7:].strip() if value[:7].lower() == "bearer " else ""


def refusal(keys: Keys, role: Role | None) -> tuple[int, str] | None:
    """(HTTP status, reason) for a caller with `role` where it may not pass at all; None where it may."""
    if keys.refusing:
        return 503, NO_KEYS
    if role is None:
        return 401, "missing or wrong key: send Authorization: Bearer KEY (or X-API-Key)"
    return None


def _metadata_key(metadata: Iterable[tuple[str, Any]] | None) -> str:
    for name, value in metadata or ():
        if name.lower() == "authorization":
            return bearer(value if isinstance(value, str) else value.decode("latin-1"))
    return ""


_KINDS: dict[tuple[bool, bool], Callable[..., grpc.RpcMethodHandler]] = {
    (False, False): grpc.unary_unary_rpc_method_handler, (False, True): grpc.unary_stream_rpc_method_handler,
    (True, False): grpc.stream_unary_rpc_method_handler, (True, True): grpc.stream_stream_rpc_method_handler}


def _grpc_refusal(keys: Keys, details: grpc.HandlerCallDetails) -> tuple[grpc.StatusCode, str] | None:
    if details.method.startswith(OPEN_GRPC):
        return None
    why = refusal(keys, keys.role(_metadata_key(details.invocation_metadata)))
    if why is None:
        return None
    return (grpc.StatusCode.UNAVAILABLE if why[0] == 503 else grpc.StatusCode.UNAUTHENTICATED), why[1]


def _refused(handler: grpc.RpcMethodHandler, code: grpc.StatusCode, message: str, aio: bool) -> grpc.RpcMethodHandler:
    """A handler of the same kind as `handler` that only aborts with `code`."""
    if aio:
        async def abort_aio(_request: Any, context: grpc.aio.ServicerContext) -> None:
            await context.abort(code, message)
        behaviour: Callable[..., Any] = abort_aio
    else:
        def abort(_request: Any, context: grpc.ServicerContext) -> None:
            context.abort(code, message)
        behaviour = abort
    make = _KINDS[(handler.request_streaming, handler.response_streaming)]
    return make(behaviour, request_deserializer=handler.request_deserializer,
                response_serializer=handler.response_serializer)


class KeyInterceptor(grpc.ServerInterceptor):
    """A gRPC server's key check: UNAUTHENTICATED without a valid key, UNAVAILABLE where the server has none."""

    def __init__(self, keys: Keys) -> None:
        self.keys = keys

    def intercept_service(self, continuation: Callable[..., Any], details: grpc.HandlerCallDetails) -> Any:
        handler = continuation(details)
        why = _grpc_refusal(self.keys, details)
        return handler if why is None or handler is None else _refused(handler, *why, aio=False)


class AioKeyInterceptor(grpc.aio.ServerInterceptor):
    """The same check for an asyncio gRPC server."""

    def __init__(self, keys: Keys) -> None:
        self.keys = keys

    async def intercept_service(self, continuation: Callable[..., Any], details: grpc.HandlerCallDetails) -> Any:
        handler = await continuation(details)
        why = _grpc_refusal(self.keys, details)
        return handler if why is None or handler is None else _refused(handler, *why, aio=True)


class _CallDetails(collections.namedtuple("_CallDetails", ("method", "timeout", "metadata", "credentials",
                                                           "wait_for_ready", "compression")),
                   grpc.ClientCallDetails):
    pass


class _SendKey(grpc.UnaryUnaryClientInterceptor, grpc.UnaryStreamClientInterceptor,
               grpc.StreamUnaryClientInterceptor, grpc.StreamStreamClientInterceptor):
    """Adds `authorization: Bearer KEY` to every call on a channel."""

    def __init__(self, key: str) -> None:
        self.header = ("authorization", f"Bearer {key}")

    def _with_key(self, d: grpc.ClientCallDetails) -> grpc.ClientCallDetails:
        return _CallDetails(d.method, d.timeout, [*(d.metadata or ()), self.header], d.credentials,
                            getattr(d, "wait_for_ready", None), getattr(d, "compression", None))

    def intercept_unary_unary(self, continuation: Any, details: Any, request: Any) -> Any:
        return continuation(self._with_key(details), request)

    def intercept_unary_stream(self, continuation: Any, details: Any, request: Any) -> Any:
        return continuation(self._with_key(details), request)

    def intercept_stream_unary(self, continuation: Any, details: Any, requests: Any) -> Any:
        return continuation(self._with_key(details), requests)

    def intercept_stream_stream(self, continuation: Any, details: Any, requests: Any) -> Any:
        return continuation(self._with_key(details), requests)


def keyed_channel(target: str, key: str | None, options: list[tuple[str, Any]]) -> grpc.Channel:
    """An insecure channel to `target` whose calls carry `key` (none: a plain channel)."""
    channel = grpc.insecure_channel(target, options=options)
    return grpc.intercept_channel(channel, _SendKey(key)) if key else channel


def http_headers(key: str | None) -> dict[str, str]:
    """The headers of a call to another service with `key`."""
    return {"Authorization": f"Bearer {key}"} if key else {}
