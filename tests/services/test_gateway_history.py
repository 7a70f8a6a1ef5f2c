"""Finished tasks' records in a real Redis: bounded by a cap and a TTL, read back by a gateway started again, out
of the gateway's memory once a task ends; and the rate limit on POST /tasks."""

from __future__ import annotations

import time
from collections.abc import Iterator

import httpx
import pytest
import redis

from services.common.processes import RedisServer, free_port
from services.decomposer.app import create_app as decomposer_app
from services.gateway.app import create_app as gateway_app
from services.gateway.history import INDEX, TaskHistory
from services.gateway.runner import TERMINAL
from services.gateway.settings import GatewaySettings
from tests.servers import serve

POUR = {"instruction": "pour water from the kettle into the cup"}


@pytest.fixture()
def private_redis() -> Iterator[RedisServer]:
    server = RedisServer().start()
    yield server
    server.stop()


def test_records_are_capped_oldest_first_and_expire(private_redis: RedisServer) -> None:
    history = TaskHistory(private_redis.url, ttl_s=100, cap=3)
    now = time.time()
    history.put({"id": "old", "created": now - 101, "status": "failed"})  # its record expired: dropped from the index
    for k in range(5):
        history.put({"id": f"t{k}", "created": now + k, "status": "failed"})
    assert history.ids() == ["t4", "t3", "t2"]
    client = redis.Redis.from_url(private_redis.url)
    assert client.zcard(INDEX) == 3 and client.get("funcanon:gateway:task:t0") is None
    assert 0 < client.ttl("funcanon:gateway:task:t4") <= 100
    again = TaskHistory(private_redis.url, ttl_s=100, cap=3)  # a gateway started again
    assert again.get("t3") == {"id": "t3", "created": now + 3, "status": "failed"} and again.get("t0") is None


def test_without_redis_the_last_records_are_kept_in_memory(private_redis: RedisServer) -> None:
    history = TaskHistory(private_redis.url, ttl_s=100, cap=10, local_items=2)
    private_redis.stop()
    for k in range(3):
        history.put({"id": f"t{k}", "created": float(k)})
    assert history.get("t2") == {"id": "t2", "created": 2.0} and history.get("t0") is None  # bounded too
    assert history.ids() == []


def _wait(url: str, task_id: str) -> dict[str, object]:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        task = httpx.get(f"{url}/tasks/{task_id}", timeout=10).json()
        if task["status"] in TERMINAL:
            return task  # type: ignore[no-any-return]
        time.sleep(0.05)
    raise AssertionError(f"task {task_id} did not end")


def test_a_gateway_started_again_still_reads_the_finished_tasks(private_redis: RedisServer) -> None:
    """Tasks that fail at once (no sim at the address): each leaves the gateway's memory when it ends, its record
    in Redis; a new gateway on the same Redis reads the last `task_history` of them, and not the older."""
    settings = GatewaySettings(redis_url=private_redis.url, sim_target=f"127.0.0.1:{free_port()}", task_history=3)
    with serve(decomposer_app()) as decomposer:
        settings = settings.model_copy(update={"decomposer_url": decomposer})
        first = gateway_app(settings)
        ids, ended = [], []
        with serve(first) as url:
            for _ in range(4):
                r = httpx.post(url + "/tasks", json=POUR, timeout=30)
                assert r.status_code == 202, r.text
                ids.append(r.json()["id"])
                ended.append(_wait(url, ids[-1]))
            deadline = time.monotonic() + 10
            while first.state.tasks.tasks and time.monotonic() < deadline:
                time.sleep(0.05)
            assert first.state.tasks.tasks == {} and first.state.tasks.runners == {}  # nothing kept in memory
        assert all(t["status"] == "failed" and "the sim service at" in str(t["failure"]) for t in ended)
        with serve(gateway_app(settings)) as url:
            for task_id, before in zip(ids[1:], ended[1:], strict=True):
                after = httpx.get(f"{url}/tasks/{task_id}", timeout=10).json()
                assert after["status"] == "failed" and after["failure"] == before["failure"]
                assert after["events"] == before["events"]
            assert httpx.get(f"{url}/tasks/{ids[0]}", timeout=10).status_code == 404  # beyond the cap
            assert httpx.get(f"{url}/tasks", timeout=10).json() == {"running": [], "finished": ids[:0:-1]}
            events = httpx.get(f"{url}/tasks/{ids[-1]}/events", timeout=10).text  # a finished task's stream ends
            assert events.count("event: status") == 2 and '"status": "failed"' in events
            assert httpx.post(f"{url}/tasks/{ids[-1]}/cancel", timeout=10).json()["status"] == "failed"


def test_post_tasks_is_rate_limited_per_key(private_redis: RedisServer) -> None:
    settings = GatewaySettings(redis_url=private_redis.url, decomposer_url=f"http://127.0.0.1:{free_port()}",
                               tasks_per_minute=2)
    with serve(gateway_app(settings)) as url:
        codes = [httpx.post(url + "/tasks", json=POUR, timeout=30, headers={"X-API-Key": "a"}).status_code
                 for _ in range(3)]
        assert codes == [503, 503, 429]  # let through twice (no decomposer at the address), then held back
        r = httpx.post(url + "/tasks", json=POUR, timeout=30, headers={"X-API-Key": "a"})
        assert r.status_code == 429 and 0 < int(r.headers["retry-after"]) <= 60 and "a minute" in r.json()["detail"]
        assert httpx.post(url + "/tasks", json=POUR, timeout=30, headers={"X-API-Key": "b"}).status_code == 503


def test_the_rate_limit_forgets_keys_that_went_quiet() -> None:
    from services.gateway.app import RateLimit

    clock = [1000.0]
    limit = RateLimit(per_minute=1, clock=lambda: clock[0])
    for k in range(10_001):
        assert limit.take(f"key-{k}") is None
    assert limit.take("key-0") == pytest.approx(60.0)  # still within its minute
    clock[0] += 61.0
    assert limit.take("fresh") is None and len(limit.calls) == 1  # the quiet ones are gone
