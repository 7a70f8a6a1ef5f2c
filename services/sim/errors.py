"""One table from the library's exceptions to HTTP statuses and gRPC codes, for both front-ends."""

from __future__ import annotations

import grpc

from funcanon.sim.session import SessionNotFound

# exception type -> (HTTP status, gRPC code); anything else is a server bug and is not caught here
ERRORS: dict[type[Exception], tuple[int, grpc.StatusCode]] = {
    SessionNotFound: (404, grpc.StatusCode.NOT_FOUND),
    ValueError: (422, grpc.StatusCode.INVALID_ARGUMENT),
    OverflowError: (429, grpc.StatusCode.RESOURCE_EXHAUSTED),
}
EXPECTED = tuple(ERRORS)


def status_of(exc: Exception) -> tuple[int, grpc.StatusCode, str]:
    for kind, (http, code) in ERRORS.items():
        if isinstance(exc, kind):
            return http, code, str(exc.args[0]) if exc.args else kind.__name__
    raise exc
