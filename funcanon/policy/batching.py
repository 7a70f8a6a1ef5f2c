"""The embedded default of the serving queue: requests on an in-process asyncio queue, answered in batches by one
task. The policy service puts the same BatchedPolicy behind a Redis Stream instead (services/policy/worker.py)."""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass

from funcanon.policy.inference import Answer, BatchedPolicy, ChunkRequest


@dataclass
class _Pending:
    request: ChunkRequest
    deadline: float  # time.monotonic()
    future: asyncio.Future[Answer]


class LocalBatcher:
    """Takes what is queued, up to `max_batch`, and while more is queued keeps taking for at most `max_wait_ms`;
    with nothing more queued it runs at once. Sampling runs in a thread, so the event loop goes on queueing."""

    def __init__(self, policy: BatchedPolicy, max_batch: int = 64, max_wait_ms: float = 2.0) -> None:
        self.policy, self.max_batch, self.max_wait_s = policy, max_batch, max_wait_ms / 1000
        self.queue: asyncio.Queue[_Pending] = asyncio.Queue()
        self._task: asyncio.Task[None] | None = None
        self.expired = 0

    async def __aenter__(self) -> LocalBatcher:
        self._task = asyncio.create_task(self._run())
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)

    async def predict(self, request: ChunkRequest, timeout_s: float) -> Answer:
        """The chunk for one request; raises its RequestError, or TimeoutError past `timeout_s`."""
        future: asyncio.Future[Answer] = asyncio.get_running_loop().create_future()
        await self.queue.put(_Pending(request, time.monotonic() + timeout_s, future))
        return await asyncio.wait_for(future, timeout_s)

    async def _batch(self) -> list[_Pending]:
        batch = [await self.queue.get()]
        until = time.monotonic() + self.max_wait_s
        while len(batch) < self.max_batch and not self.queue.empty() and time.monotonic() < until:
            batch.append(self.queue.get_nowait())
        now = time.monotonic()
        live = [p for p in batch if p.deadline > now and not p.future.done()]
        self.expired += len(batch) - len(live)
        return live

    async def _run(self) -> None:
        while True:
            batch = await self._batch()
            if not batch:
                continue
            results = await asyncio.to_thread(self.policy.answer, [p.request for p in batch])
            for p, r in zip(batch, results, strict=True):
                if p.future.done():
                    continue
                if isinstance(r, Exception):
                    p.future.set_exception(r)
                else:
                    p.future.set_result(r)
