"""`python -m services.policy`: the policy front-end, gRPC (FUNCANON_GRPC_PORT, default 50051) and the HTTP
mirror (FUNCANON_PORT, default 8003) on one dispatcher. FUNCANON_QUEUE=redis (default) queues requests for the
workers (`python -m services.policy.worker`); FUNCANON_QUEUE=local answers them in this process."""

from __future__ import annotations

import asyncio
import hashlib
import signal
from collections.abc import Iterator
from contextlib import contextmanager

import redis.asyncio as aioredis
import uvicorn

from funcanon.policy.checkpoint import load_policy
from services.common.cache import ByteStore
from services.common.logging import configure_logging
from services.policy.app import create_app
from services.policy.convert import to_info
from services.policy.dispatch import Dispatcher, LocalDispatcher, RedisDispatcher
from services.policy.grpc_server import drain, serve
from services.policy.settings import PolicySettings
from services.policy.worker import build_policy


class _Server(uvicorn.Server):
    """uvicorn without its own signal handling: main() stops both servers on SIGTERM and exits cleanly."""

    @contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield


async def main() -> None:
    s = PolicySettings()
    configure_logging("policy", s.log_level)
    if s.queue not in ("redis", "local"):
        raise SystemExit(f"FUNCANON_QUEUE must be redis or local, not '{s.queue}'")
    store = ByteStore(s.redis_url)
    dispatcher: Dispatcher
    if s.queue == "local":
        policy = build_policy(s, store)
        config = policy.model.config
        dispatcher = LocalDispatcher(policy, s)
    else:
        client = aioredis.Redis.from_url(s.redis_url, socket_timeout=5, socket_connect_timeout=2)
        config = load_policy(s.ckpt).config
        dispatcher = RedisDispatcher(client, s, config.obs_horizon)
    info = to_info(config, hashlib.sha256(s.ckpt.read_bytes()).hexdigest())
    await dispatcher.start()
    server, _, _ = await serve(dispatcher, s, info, s.host, s.grpc_port)
    app = create_app(s, dispatcher, info, readiness={"redis": store.ping})
    http = _Server(uvicorn.Config(app, host=s.host, port=s.port, log_config=None))
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, lambda: setattr(http, "should_exit", True))
    try:
        await http.serve()
    finally:
        await drain(server)
        await dispatcher.close()


if __name__ == "__main__":
    asyncio.run(main())
