"""gRPC front-end of the policy: PolicyService (Predict, StreamActions, Info) over a Dispatcher, with health checking,
reflection and keepalive. Every call needs a deadline; bad observations get INVALID_ARGUMENT, unknown mesh keys
NOT_FOUND; stopping drains the calls in flight."""

from __future__ import annotations

import asyncio
import logging
import time
from collections import deque
from collections.abc import AsyncIterator

import grpc

from services.common.auth import AioKeyInterceptor, Keys
from services.common.grpc_setup import KEEPALIVE, NOT_SERVING, SERVING, add_health_and_reflection
from services.gen.funcanon.v1 import policy_pb2, policy_pb2_grpc
from services.policy.convert import PolicyError
from services.policy.dispatch import Dispatcher
from services.policy.settings import PolicySettings

log = logging.getLogger("funcanon.policy.grpc")
SERVICE = policy_pb2.DESCRIPTOR.services_by_name["PolicyService"].full_name


class PolicyServicer(policy_pb2_grpc.PolicyServiceServicer):
    def __init__(self, dispatcher: Dispatcher, settings: PolicySettings, info: policy_pb2.PolicyInfo) -> None:
        self.dispatcher, self.s, self.info = dispatcher, settings, info
        self.dropped = 0  # stream chunks dropped as stale or for a slow client

    @staticmethod
    async def _remaining(context: grpc.aio.ServicerContext) -> float:
        remaining = context.time_remaining()
        if remaining is None:
            await context.abort(grpc.StatusCode.INVALID_ARGUMENT,
                                "set a deadline on the call: the policy service refuses calls without one")
        return float(remaining)

    async def Info(self, request: policy_pb2.InfoRequest, context: grpc.aio.ServicerContext
                   ) -> policy_pb2.PolicyInfo:
        return self.info

    async def Predict(self, request: policy_pb2.PredictRequest, context: grpc.aio.ServicerContext
                      ) -> policy_pb2.ActionChunk:
        remaining = await self._remaining(context)
        try:
            return await self.dispatcher.predict(request.observation, remaining)
        except PolicyError as e:
            await context.abort(e.code, e.message)
            raise  # abort raises; this line is for the type checker

    async def StreamActions(self, request_iterator: AsyncIterator[policy_pb2.PolicyObservation],
                            context: grpc.aio.ServicerContext) -> AsyncIterator[policy_pb2.ActionChunk]:
        """Each observation is answered as soon as its chunk is ready. The outgoing queue holds at most
        `stream_queue` chunks: a slow client loses the oldest, and a chunk older than one already sent is
        dropped (it answers a stale observation)."""
        end = time.monotonic() + await self._remaining(context)
        out: deque[policy_pb2.ActionChunk | PolicyError | None] = deque()
        ready = asyncio.Event()
        tasks: set[asyncio.Task[None]] = set()
        sent_step = -1

        def put(item: policy_pb2.ActionChunk | PolicyError | None) -> None:
            if isinstance(item, policy_pb2.ActionChunk):
                chunks = [x for x in out if isinstance(x, policy_pb2.ActionChunk)]
                if len(chunks) >= self.s.stream_queue:
                    out.remove(chunks[0])
                    self.dropped += 1
            out.append(item)
            ready.set()

        async def answer(obs: policy_pb2.PolicyObservation) -> None:
            try:
                timeout = min(self.s.stream_request_timeout_s, end - time.monotonic())
                put(await self.dispatcher.predict(obs, timeout))
            except PolicyError as e:
                put(e)

        async def read() -> None:
            async for obs in request_iterator:
                task = asyncio.create_task(answer(obs))
                tasks.add(task)
                task.add_done_callback(tasks.discard)
            await asyncio.gather(*tasks)
            put(None)

        reader = asyncio.create_task(read())
        try:
            while True:
                await ready.wait()
                ready.clear()
                while out:
                    item = out.popleft()
                    if item is None:
                        return
                    if isinstance(item, PolicyError):
                        await context.abort(item.code, item.message)
                        return
                    if item.step_index < sent_step:
                        self.dropped += 1
                        continue
                    sent_step = item.step_index
                    yield item
        finally:
            reader.cancel()
            for task in list(tasks):
                task.cancel()


async def serve(dispatcher: Dispatcher, settings: PolicySettings, info: policy_pb2.PolicyInfo, host: str,
                port: int) -> tuple[grpc.aio.Server, int, PolicyServicer]:
    """Start the server on the running loop; returns it, the bound port (0 picks one) and the servicer."""
    server = grpc.aio.server(options=KEEPALIVE, interceptors=[AioKeyInterceptor(Keys.of(settings))])
    servicer = PolicyServicer(dispatcher, settings, info)
    policy_pb2_grpc.add_PolicyServiceServicer_to_server(servicer, server)
    health = add_health_and_reflection(server, [SERVICE], aio=True)
    bound = server.add_insecure_port(f"{host}:{port}")
    await server.start()
    for name in ("", SERVICE):
        await health.set(name, SERVING)
    server.health = health
    return server, bound, servicer


async def drain(server: grpc.aio.Server, grace_s: float = 5.0) -> None:
    """Say NOT_SERVING, refuse new calls, and let the calls in flight finish (for at most `grace_s`)."""
    health = getattr(server, "health", None)
    if health is not None:
        for name in ("", SERVICE):
            await health.set(name, NOT_SERVING)
    await server.stop(grace_s)
