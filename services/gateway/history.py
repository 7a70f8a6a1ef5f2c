"""Finished tasks' records, kept in Redis so that they outlive the gateway and stay bounded: each for
`ttl_s`, at most `cap` of them (the oldest dropped first). While Redis is down the last few are served from
memory."""

from __future__ import annotations

import json
import logging
import time
from typing import Any

import redis

from services.common.cache import ByteStore

log = logging.getLogger("funcanon.gateway")
INDEX = "funcanon:gateway:tasks"  # a sorted set of the kept records' ids, by when each task was created


class TaskHistory:
    """GET and PUT of task records (`Task.public()` dicts) by id."""

    def __init__(self, url: str, ttl_s: int, cap: int, local_items: int = 64) -> None:
        self.store = ByteStore(url, prefix="funcanon:gateway", local_items=local_items)
        self.ttl_s, self.cap = ttl_s, cap

    def put(self, record: dict[str, Any]) -> None:
        self.store.set(f"task:{record['id']}", json.dumps(record).encode(), self.ttl_s)
        try:
            client = self.store.client
            client.zadd(INDEX, {record["id"]: float(record.get("created", time.time()))})
            client.zremrangebyscore(INDEX, "-inf", time.time() - self.ttl_s)  # those whose records expired
            # the oldest beyond the cap
            over: list[bytes] = client.zrange(INDEX, 0, -self.cap - 1)  # type: ignore[assignment]
            if over:
                client.delete(*[f"funcanon:gateway:task:{i.decode()}" for i in over])
                client.zrem(INDEX, *over)
        except redis.RedisError as e:
            log.warning("task history: Redis unavailable, the record is kept in memory only",
                        extra={"error": str(e)})

    def get(self, task_id: str) -> dict[str, Any] | None:
        data = self.store.get(f"task:{task_id}")
        return None if data is None else json.loads(data)

    def ids(self) -> list[str]:
        """The kept records' ids, newest first ([] while Redis is down)."""
        try:
            ids: list[bytes] = self.store.client.zrevrange(INDEX, 0, -1)  # type: ignore[assignment]
            return [i.decode() for i in ids]
        except redis.RedisError:
            return []
