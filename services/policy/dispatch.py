"""How the front-end gets a chunk for an observation: over the Redis Stream from the workers, or, with no Redis
(FUNCANON_QUEUE=local), from an in-process batcher. Both check the request first and raise PolicyError."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
import uuid
from collections import OrderedDict
from typing import Any, Protocol

import grpc
import redis
import redis.asyncio as aioredis

from funcanon.policy.batching import LocalBatcher
from funcanon.policy.inference import BatchedPolicy, check
from services.gen.funcanon.v1 import policy_pb2
from services.policy.convert import PolicyError, status_of, to_proto, to_request
from services.policy.settings import PolicySettings
from services.policy.streams import ALIVE_S, REPLIES, STREAM, WORKERS

log = logging.getLogger("funcanon.policy.dispatch")


class Dispatcher(Protocol):
    async def start(self) -> None: ...
    async def close(self) -> None: ...
    async def predict(self, obs: policy_pb2.PolicyObservation, timeout_s: float) -> policy_pb2.ActionChunk: ...


def checked(obs: policy_pb2.PolicyObservation, obs_horizon: int) -> None:
    """INVALID_ARGUMENT before anything is queued."""
    try:
        check(to_request(obs, obs_horizon), obs_horizon)
    except ValueError as e:
        raise status_of(e) from None


class LocalDispatcher:
    """The embedded default: a LocalBatcher over the policy in this process."""

    def __init__(self, policy: BatchedPolicy, settings: PolicySettings) -> None:
        self.policy = policy
        self.batcher = LocalBatcher(policy, settings.max_batch, settings.max_wait_ms)

    async def start(self) -> None:
        await self.batcher.__aenter__()

    async def close(self) -> None:
        await self.batcher.__aexit__()

    async def predict(self, obs: policy_pb2.PolicyObservation, timeout_s: float) -> policy_pb2.ActionChunk:
        checked(obs, self.policy.obs_horizon)
        try:
            chunk = await self.batcher.predict(to_request(obs, self.policy.obs_horizon), timeout_s)
        except TimeoutError:
            raise PolicyError(grpc.StatusCode.DEADLINE_EXCEEDED, "no chunk before the deadline") from None
        except Exception as e:
            raise status_of(e) from None
        return to_proto(chunk, obs)


LISTEN_BLOCK_MS = 500  # how long one XREAD of the reply stream waits, and so how long close() waits for the listener


class RedisDispatcher:
    """Requests go on the stream with this front-end's reply stream; one listener reads every reply and hands it
    to the waiting call. A second reply for a request (after a redelivery) is dropped and counted; when Redis goes
    away the calls waiting on it fail with UNAVAILABLE."""

    def __init__(self, client: aioredis.Redis, settings: PolicySettings, obs_horizon: int) -> None:
        self.client, self.s, self.obs_horizon = client, settings, obs_horizon
        self.id = uuid.uuid4().hex[:12]
        self.replies = REPLIES + self.id
        self.pending: dict[str, asyncio.Future[policy_pb2.ActionChunk]] = {}
        self.answered: OrderedDict[str, None] = OrderedDict()  # recent request ids, to tell duplicates
        self.duplicates = 0
        self.known_meshes: dict[str, float] = {}
        self._listener: asyncio.Task[None] | None = None
        self._stopping = asyncio.Event()
        self._worker_seen: float | None = None  # when a live worker was last seen (monotonic); None: never yet
        self._workers_checked = 0.0

    async def start(self) -> None:
        self._listener = asyncio.create_task(self._listen())

    async def close(self) -> None:
        """Stop the listener between reads rather than cancel it: redis-py can swallow a cancel that lands in a
        blocking XREAD (redis/redis-py#2028), which left the front-end hanging on SIGTERM."""
        self._stopping.set()
        if self._listener is not None:
            await asyncio.wait({self._listener}, timeout=LISTEN_BLOCK_MS / 1000 + self.s.redis_backoff_max_s + 1)
            if not self._listener.done():
                log.warning("reply listener did not stop; abandoning it")
                self._listener.cancel()
        with contextlib.suppress(redis.RedisError):
            await self.client.delete(self.replies)
        await self.client.aclose()

    async def _mesh_exists(self, key: str) -> bool:
        if self.known_meshes.get(key, 0.0) > time.monotonic():
            return True
        if await self.client.exists(f"funcanon:mesh:{key}"):
            self.known_meshes[key] = time.monotonic() + 60
            return True
        return False

    async def predict(self, obs: policy_pb2.PolicyObservation, timeout_s: float) -> policy_pb2.ActionChunk:
        checked(obs, self.obs_horizon)
        deadline = time.monotonic() + timeout_s
        request_id = uuid.uuid4().hex
        future: asyncio.Future[policy_pb2.ActionChunk] = asyncio.get_running_loop().create_future()
        self.pending[request_id] = future
        try:
            await self._enqueue(obs, request_id, deadline)
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise PolicyError(grpc.StatusCode.DEADLINE_EXCEEDED, "no chunk before the deadline")
                try:
                    return await asyncio.wait_for(asyncio.shield(future), min(0.5, left))
                except TimeoutError:
                    if await self._no_workers():
                        raise PolicyError(grpc.StatusCode.UNAVAILABLE, "no policy worker is alive: none has said so "
                                          f"in the last {self.s.no_worker_s:g} s (python -m services.policy.worker)"
                                          ) from None
        finally:
            self.pending.pop(request_id, None)

    async def _no_workers(self) -> bool:
        """Whether the workers, once seen (a heartbeat, or a reply), have all been silent for `no_worker_s`: asked of
        Redis at most every 0.25 s; a Redis that does not answer counts as a worker seen, and a worker never seen
        yet as a stack still starting."""
        now = time.monotonic()
        if now - self._workers_checked >= 0.25:
            self._workers_checked = now
            try:
                if await self.client.zcount(WORKERS, time.time() - ALIVE_S, "+inf"):
                    self._worker_seen = now
            except redis.RedisError:
                if self._worker_seen is not None:
                    self._worker_seen = now
        return self._worker_seen is not None and now - self._worker_seen > self.s.no_worker_s

    async def _enqueue(self, obs: policy_pb2.PolicyObservation, request_id: str, deadline: float) -> None:
        """XADD with bounded backoff while Redis is unreachable; UNAVAILABLE when the deadline comes first."""
        q = policy_pb2.QueuedRequest(request_id=request_id, reply_to=self.replies, observation=obs,
                                     deadline=time.time() + (deadline - time.monotonic()))
        backoff = 0.05
        while True:
            try:
                for key in (obs.object_mesh_key, obs.actor_mesh_key):
                    if key and not await self._mesh_exists(key):
                        raise PolicyError(grpc.StatusCode.NOT_FOUND,
                                          f"no mesh stored under key {key}: upload it to the aligner first")
                await self.client.xadd(STREAM, {b"request": q.SerializeToString()})
                return
            except (redis.ConnectionError, redis.TimeoutError) as e:
                if time.monotonic() + backoff > deadline:
                    raise PolicyError(grpc.StatusCode.UNAVAILABLE, f"the request queue (Redis) is unreachable: "
                                                                   f"{e}") from None
                await asyncio.sleep(backoff)
                backoff = min(backoff * 2, self.s.redis_backoff_max_s)

    def _deliver(self, reply: policy_pb2.WorkerReply) -> None:
        self._worker_seen = time.monotonic()  # a worker answered: one was alive just now
        future = self.pending.get(reply.request_id)
        if reply.request_id in self.answered or future is None or future.done():
            self.duplicates += reply.request_id in self.answered
            return
        self.answered[reply.request_id] = None
        while len(self.answered) > 100_000:
            self.answered.popitem(last=False)
        if reply.HasField("error"):
            future.set_exception(PolicyError(_status(reply.error.code), reply.error.message))
        else:
            future.set_result(reply.chunk)

    def _fail_pending(self, why: str) -> None:
        for future in self.pending.values():
            if not future.done():
                future.set_exception(PolicyError(grpc.StatusCode.UNAVAILABLE, why))

    async def _listen(self) -> None:
        last, backoff = "0-0", 0.05
        while not self._stopping.is_set():
            try:
                got: Any = await self.client.xread({self.replies: last}, count=512, block=LISTEN_BLOCK_MS)
                backoff = 0.05
                ids = []
                for _, entries in got or []:
                    for entry_id, fields in entries:
                        last = entry_id
                        ids.append(entry_id)
                        self._deliver(policy_pb2.WorkerReply.FromString(fields[b"reply"]))
                if ids:
                    await self.client.xdel(self.replies, *ids)
            except (redis.ConnectionError, redis.TimeoutError) as e:
                self._fail_pending(f"the request queue (Redis) went away: {e}")
                log.warning("redis unavailable, retrying", extra={"error": str(e), "backoff_s": backoff})
                await asyncio.sleep(backoff)
                backoff = min(backoff * 2, self.s.redis_backoff_max_s)


def _status(value: int) -> grpc.StatusCode:
    """The status code of its number on the wire."""
    return next((c for c in grpc.StatusCode if c.value[0] == value), grpc.StatusCode.UNKNOWN)
