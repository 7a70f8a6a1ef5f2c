"""A policy worker: reads batches of requests from the Redis Stream in a consumer group, answers them with one
batched sampling, replies on each caller's reply stream, then XACKs. Entries of a dead worker are taken over
(XAUTOCLAIM) after `claim_idle_ms`. An entry delivered more than `max_deliveries` times, or one the model fails
on, goes to the dead-letter stream and its caller gets an error. Redis going away is waited out with backoff.

`python -m services.policy.worker` runs one; start one per core."""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
import time
import uuid
from typing import Any

import grpc
import redis
import torch

from funcanon.policy.checkpoint import load_policy
from funcanon.policy.compiled import attach_compiled
from funcanon.policy.inference import BatchedPolicy, CloudCache
from services.common.aligned import AlignedFrames
from services.common.cache import ByteStore
from services.common.logging import configure_logging
from services.common.meshes import MeshStore
from services.gen.funcanon.v1 import policy_pb2
from services.policy.convert import PolicyError, status_of, to_proto, to_request
from services.policy.settings import PolicySettings
from services.policy.streams import BATCH_SIZES, BEAT_S, DEAD, GROUP, REPLY_MAXLEN, STREAM, WORKERS, ensure_group

log = logging.getLogger("funcanon.policy.worker")
Entry = tuple[str, dict[bytes, bytes]]


def _id(entry_id: bytes | str) -> str:
    return entry_id.decode() if isinstance(entry_id, bytes) else entry_id


class Worker:
    def __init__(self, policy: BatchedPolicy, client: redis.Redis, settings: PolicySettings,
                 name: str | None = None) -> None:
        self.policy, self.client, self.s = policy, client, settings
        self.name = name or f"worker-{os.getpid()}-{uuid.uuid4().hex[:6]}"
        self._next_claim = 0.0

    def _read(self, block_ms: int | None, count: int) -> list[Entry]:
        got: Any = self.client.xreadgroup(GROUP, self.name, {STREAM: ">"}, count=count, block=block_ms)
        return [(_id(i), f) for _, entries in got or [] for i, f in entries]

    def _reclaim(self) -> list[Entry]:
        """Entries idle past claim_idle_ms in any consumer's pending list (a dead or stuck worker's); those
        delivered too often go to the dead-letter stream."""
        got: Any = self.client.xautoclaim(STREAM, GROUP, self.name, self.s.claim_idle_ms, "0-0",
                                          count=self.s.max_batch)
        claimed = got[1]
        keep = []
        for entry_id, fields in claimed:
            entry_id = _id(entry_id)
            info: Any = self.client.xpending_range(STREAM, GROUP, min=entry_id, max=entry_id, count=1)
            delivered = int(info[0]["times_delivered"]) if info else 1
            if delivered > self.s.max_deliveries:
                self._dead(entry_id, fields, f"delivered {delivered} times without an answer")
            else:
                keep.append((entry_id, fields))
        if keep:
            log.info("reclaimed entries", extra={"worker": self.name, "entries": len(keep)})
        return keep

    def _dead(self, entry_id: str, fields: dict[Any, Any], reason: str) -> None:
        """Move an entry to the dead-letter stream, tell its caller, and XACK it."""
        pipe = self.client.pipeline()
        pipe.xadd(DEAD, {**fields, b"reason": reason.encode(), b"worker": self.name.encode()}, maxlen=REPLY_MAXLEN)
        try:
            q = policy_pb2.QueuedRequest.FromString(fields[b"request"])
            err = policy_pb2.WorkerError(code=grpc.StatusCode.INTERNAL.value[0], message=f"dead-lettered: {reason}")
            pipe.xadd(q.reply_to, {b"reply": policy_pb2.WorkerReply(request_id=q.request_id, error=err)
                                   .SerializeToString()}, maxlen=REPLY_MAXLEN)
        except Exception:  # an entry that does not parse has no caller to tell
            pass
        pipe.xack(STREAM, GROUP, entry_id)
        pipe.execute()
        log.warning("dead-lettered", extra={"entry": entry_id, "reason": reason})

    def step(self, block_ms: int = 1000) -> int:
        """One batch: reclaimed entries first, else new ones (topped up while more are queued, for at most
        max_wait_ms). Returns how many entries it handled."""
        entries: list[Entry] = []
        if time.monotonic() >= self._next_claim:
            self._next_claim = time.monotonic() + self.s.claim_idle_ms / 2000
            entries = self._reclaim()
        if not entries:
            entries = self._read(block_ms, self.s.max_batch)
            until = time.monotonic() + self.s.max_wait_ms / 1000
            while entries and len(entries) < self.s.max_batch and time.monotonic() < until:
                more = self._read(None, self.s.max_batch - len(entries))
                if not more:
                    break
                entries += more
        if entries:
            self.handle(entries)
        return len(entries)

    def handle(self, entries: list[Entry]) -> None:
        now = time.time()
        live: list[tuple[str, policy_pb2.QueuedRequest]] = []
        replies: list[tuple[policy_pb2.QueuedRequest, Any]] = []
        for entry_id, fields in entries:
            try:
                q = policy_pb2.QueuedRequest.FromString(fields[b"request"])
            except Exception:
                self._dead(entry_id, fields, "the entry is not a QueuedRequest")
                continue
            if q.deadline and q.deadline < now:
                replies.append((q, PolicyError(grpc.StatusCode.DEADLINE_EXCEEDED, "the deadline passed in the queue")))
            else:
                live.append((entry_id, q))
        requests: list[Any] = []
        for _, q in live:
            try:
                requests.append(to_request(q.observation, self.policy.obs_horizon))
            except Exception as e:
                requests.append(e)
        ok = [r for r in requests if not isinstance(r, Exception)]
        answers = iter(self.policy.answer(ok)) if ok else iter(())
        pipe = self.client.pipeline()
        for (entry_id, q), r in zip(live, requests, strict=True):
            result = r if isinstance(r, Exception) else next(answers)
            if isinstance(result, Exception) and status_of(result).code == grpc.StatusCode.INTERNAL:
                pipe.xadd(DEAD, {b"request": q.SerializeToString(), b"reason": str(result)[:500].encode(),
                                 b"worker": self.name.encode()}, maxlen=REPLY_MAXLEN)
                log.warning("the model failed on a request", extra={"entry": entry_id, "error": str(result)[:200]})
            replies.append((q, result))
        for q, result in replies:
            reply = policy_pb2.WorkerReply(request_id=q.request_id)
            if isinstance(result, Exception):
                status = status_of(result)
                reply.error.CopyFrom(policy_pb2.WorkerError(code=status.code.value[0], message=status.message))
            else:
                reply.chunk.CopyFrom(to_proto(result, q.observation))
            pipe.xadd(q.reply_to, {b"reply": reply.SerializeToString()}, maxlen=REPLY_MAXLEN)
        if ok:
            pipe.hincrby(BATCH_SIZES, str(len(ok)), 1)
        pipe.xack(STREAM, GROUP, *[entry_id for entry_id, _ in entries])
        pipe.execute()

    def run(self, stop: threading.Event) -> None:
        """Serve until `stop` is set; Redis errors are waited out with bounded backoff (the group is made again
        after a Redis restart)."""
        backoff = 0.05
        while not stop.is_set():
            try:
                ensure_group(self.client)
                while not stop.is_set():
                    self.step()
                    if self.s.heartbeat_file is not None:
                        self.s.heartbeat_file.touch()
                    backoff = 0.05
            except (redis.ConnectionError, redis.TimeoutError) as e:
                log.warning("redis unavailable, retrying", extra={"error": str(e), "backoff_s": backoff})
            except redis.ResponseError as e:
                if "NOGROUP" not in str(e):
                    raise
            stop.wait(backoff)
            backoff = min(backoff * 2, self.s.redis_backoff_max_s)


def heartbeat(client: redis.Redis, name: str, stop: threading.Event) -> threading.Thread:
    """Say every BEAT_S that this worker is alive (WORKERS), from its start, so that a front-end can tell that no
    worker is left; the name is taken out when the worker stops."""
    def beat() -> None:
        while True:
            with contextlib.suppress(redis.RedisError):  # Redis away: the front-ends give the benefit of the doubt
                client.zadd(WORKERS, {name: time.time()})
            if stop.wait(BEAT_S):
                break
        with contextlib.suppress(redis.RedisError):
            client.zrem(WORKERS, name)

    thread = threading.Thread(target=beat, name="heartbeat", daemon=True)
    thread.start()
    return thread


def build_policy(s: PolicySettings, store: ByteStore) -> BatchedPolicy:
    torch.set_num_threads(s.torch_threads)
    model = load_policy(s.ckpt)
    if s.compiled:
        attach_compiled(model, s.ckpt)  # logs the packages it found
    if s.freeze and not model.compiled_for(range(1, s.max_batch + 1)):  # the frozen UNet serves what they leave
        model.freeze_for_inference()
    meshes = MeshStore(store, s.cache_ttl_s)
    return BatchedPolicy(model, CloudCache(meshes, s.frames, model.config.n_points, store,
                                           aligned=AlignedFrames(store)))


def main() -> None:
    s = PolicySettings()
    configure_logging("policy-worker", s.log_level)
    client = redis.Redis.from_url(s.redis_url, socket_timeout=5, socket_connect_timeout=2,
                                  health_check_interval=10)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    name = f"worker-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    beats = heartbeat(client, name, stop)  # from the start: a worker loading its model is one on its way
    worker = Worker(build_policy(s, ByteStore(s.redis_url)), client, s, name)
    log.info("worker ready", extra={"worker": worker.name, "max_batch": s.max_batch})
    worker.run(stop)
    beats.join(2)


if __name__ == "__main__":
    main()
