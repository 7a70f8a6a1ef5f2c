"""A byte store on Redis that never takes the service down: on a Redis error it misses and says so."""

from __future__ import annotations

import logging
import time
from collections import OrderedDict

import redis

log = logging.getLogger("funcanon.cache")


class ByteStore:
    """GET/SET of bytes under `prefix:key` in Redis, with a small in-process LRU that also serves while Redis
    is down. `degraded` is true while the last Redis call failed (retried after `retry_s`)."""

    def __init__(self, url: str, prefix: str = "funcanon", local_items: int = 64, timeout_s: float = 0.25,
                 retry_s: float = 2.0) -> None:
        self.prefix = prefix
        self.client = redis.Redis.from_url(url, socket_timeout=timeout_s, socket_connect_timeout=timeout_s)
        self.local: OrderedDict[str, bytes] = OrderedDict()
        self.local_items = local_items
        self.retry_s = retry_s
        self._down_since: float | None = None

    @property
    def degraded(self) -> bool:
        return self._down_since is not None

    def _redis_ok(self) -> bool:
        return self._down_since is None or time.monotonic() - self._down_since > self.retry_s

    def _failed(self, e: Exception) -> None:
        if self._down_since is None:
            log.warning("redis unavailable, serving without it", extra={"error": str(e)})
        self._down_since = time.monotonic()

    def _remember(self, key: str, value: bytes) -> None:
        self.local[key] = value
        self.local.move_to_end(key)
        while len(self.local) > self.local_items:
            self.local.popitem(last=False)

    def get(self, key: str) -> bytes | None:
        if self._redis_ok():
            try:
                value = self.client.get(f"{self.prefix}:{key}")
                self._down_since = None
                if value is not None:
                    return bytes(value)  # type: ignore[arg-type]
            except redis.RedisError as e:
                self._failed(e)
        return self.local.get(key)

    def set(self, key: str, value: bytes, ttl_s: int | None = None) -> None:
        self._remember(key, value)
        if self._redis_ok():
            try:
                self.client.set(f"{self.prefix}:{key}", value, ex=ttl_s)
                self._down_since = None
            except redis.RedisError as e:
                self._failed(e)

    def ping(self) -> bool:
        try:
            ok = bool(self.client.ping())
            self._down_since = None
            return ok
        except redis.RedisError as e:
            self._failed(e)
            return False
