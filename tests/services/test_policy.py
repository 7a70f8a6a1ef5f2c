"""The policy service over real sockets and a real Redis: the gRPC front-end and the HTTP mirror as a process,
workers as processes on the Redis Stream, a small randomly initialised policy. Redelivery, duplicate replies,
the dead-letter stream and a Redis restart are provoked on purpose."""

from __future__ import annotations

import hashlib
import math
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import grpc
import httpx
import numpy as np
import pytest
import redis
from grpc_health.v1 import health_pb2, health_pb2_grpc

from funcanon.objects import make_object
from funcanon.policy.checkpoint import save_policy
from funcanon.policy.config import PolicyConfig
from funcanon.policy.model import FuncDiffuser
from services.common.cache import ByteStore
from services.common.meshes import MeshStore
from services.common.processes import RedisServer, free_port, start_module, wait_for
from services.gen.funcanon.v1 import policy_pb2, policy_pb2_grpc
from services.policy.streams import DEAD, GROUP, REPLIES, STREAM, ensure_group

SMALL = PolicyConfig(n_points=64, down_dims=(16, 32), cloud_features=16, pose_features=16, verb_features=8,
                     n_action_steps=6, symmetric_yaw="world")
POSE = [0.1, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0] * 2


class Stack:
    """Redis, the front-end and the workers of one test module."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.redis = RedisServer().start()
        ckpt = tmp / "model.pt"
        save_policy(FuncDiffuser(SMALL).eval(), ckpt)
        self.grpc_port, self.http_port = free_port(), free_port()
        self.env = {"FUNCANON_REDIS_URL": self.redis.url, "FUNCANON_CKPT": str(ckpt), "FUNCANON_HOST": "127.0.0.1",
                    "FUNCANON_GRPC_PORT": str(self.grpc_port), "FUNCANON_PORT": str(self.http_port),
                    "FUNCANON_CLAIM_IDLE_MS": "800", "FUNCANON_MAX_DELIVERIES": "2", "FUNCANON_LOG_LEVEL": "WARNING",
                    # the redelivery tests leave no worker alive for a while on purpose: calls wait for the next
                    "FUNCANON_NO_WORKER_S": "60"}
        self.store_meshes()
        self.frontend = start_module("services.policy", self.env, tmp / "frontend.log")
        self.workers = [start_module("services.policy.worker", self.env, tmp / "worker0.log")]
        self.channel = grpc.insecure_channel(f"127.0.0.1:{self.grpc_port}")
        self.stub = policy_pb2_grpc.PolicyServiceStub(self.channel)
        health = health_pb2_grpc.HealthStub(self.channel)

        def serving() -> bool:
            try:
                return health.Check(health_pb2.HealthCheckRequest(), timeout=1).status == 1  # type: ignore[no-any-return]
            except grpc.RpcError:
                return False

        wait_for(serving, 60, f"the policy front-end did not start: {(tmp / 'frontend.log').read_text()[-2000:]}")
        self.predict(self.obs(), timeout=60)  # the worker has loaded its model and aligned the cup

    def store_meshes(self) -> None:
        """What the aligner does with an upload: the file under its SHA-256."""
        store = MeshStore(ByteStore(self.redis.url))
        self.keys = {}
        for category in ("cup", "kettle"):
            path = self.tmp / f"{category}.obj"
            make_object(category, 1).mesh.export(path)
            self.keys[category] = store.add(path.read_bytes(), "obj")

    def obs(self, **kw: Any) -> policy_pb2.PolicyObservation:
        fields: dict[str, Any] = {"relative_pose": POSE, "verb": "grasp", "object_mesh_key": self.keys["cup"],
                                  "timestamp": 12.5, "step_index": 3, **kw}
        return policy_pb2.PolicyObservation(**fields)

    def predict(self, obs: policy_pb2.PolicyObservation, timeout: float | None = 20) -> policy_pb2.ActionChunk:
        return self.stub.Predict(policy_pb2.PredictRequest(observation=obs), timeout=timeout)  # type: ignore[no-any-return]

    def close(self) -> None:
        self.channel.close()
        for p in [self.frontend, *self.workers]:
            p.terminate()
        for p in [self.frontend, *self.workers]:
            try:
                p.wait(15)
            except Exception:
                p.kill()
        self.redis.stop()


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    s = Stack(tmp_path_factory.mktemp("policy"))
    yield s
    s.close()


def test_predict_returns_a_stamped_chunk(stack: Stack) -> None:
    chunk = stack.predict(stack.obs(seed=4))
    assert chunk.horizon == SMALL.horizon and len(chunk.poses) == 9 * SMALL.horizon
    assert len(chunk.gripper) == len(chunk.progress) == SMALL.horizon
    assert chunk.observation_timestamp == 12.5 and chunk.step_index == 3 and chunk.batch_size >= 1
    again = stack.predict(stack.obs(seed=4))
    assert np.allclose(chunk.poses, again.poses, atol=1e-4)  # same seed, same chunk


def test_info_reports_the_served_checkpoints_configuration(stack: Stack) -> None:
    info = stack.stub.Info(policy_pb2.InfoRequest(), timeout=10)
    sha = hashlib.sha256((stack.tmp / "model.pt").read_bytes()).hexdigest()
    assert (info.obs_horizon, info.horizon, info.n_action_steps, info.symmetric_yaw, info.checkpoint_sha256) == \
        (SMALL.obs_horizon, SMALL.horizon, 6, "world", sha)  # what the gateway feeds the policy by
    r = httpx.get(f"http://127.0.0.1:{stack.http_port}/policy/info", timeout=10)
    assert r.status_code == 200 and r.json() == {"obs_horizon": SMALL.obs_horizon, "horizon": SMALL.horizon,
                                                 "n_action_steps": 6, "symmetric_yaw": "world",
                                                 "checkpoint_sha256": sha}


def test_concurrent_requests_share_forward_passes_and_each_gets_its_own_answer(stack: Stack) -> None:
    futures = [stack.stub.Predict.future(policy_pb2.PredictRequest(observation=stack.obs(seed=k, step_index=k)),
                                         timeout=30) for k in range(24)]
    chunks = [f.result() for f in futures]
    assert [c.step_index for c in chunks] == list(range(24))
    assert max(c.batch_size for c in chunks) > 1
    alone = stack.predict(stack.obs(seed=7, step_index=7))
    assert np.allclose(chunks[7].poses, alone.poses, atol=1e-4)
    sizes = redis.Redis.from_url(stack.redis.url).hgetall("funcanon:policy:batch_sizes")
    assert sum(int(k) * int(v) for k, v in sizes.items()) >= 24


@pytest.mark.parametrize(("kw", "code", "needle"), [
    ({"relative_pose": [0.1] * 5}, grpc.StatusCode.INVALID_ARGUMENT, "2 x 9"),
    ({"relative_pose": [math.nan] * 18}, grpc.StatusCode.INVALID_ARGUMENT, "NaN"),
    ({"relative_pose": [math.inf] * 18}, grpc.StatusCode.INVALID_ARGUMENT, "infinite"),
    ({"verb": "juggle"}, grpc.StatusCode.INVALID_ARGUMENT, "unknown verb"),
    ({"object_mesh_key": "f" * 64}, grpc.StatusCode.NOT_FOUND, "f" * 64),
    ({"object_mesh_key": "../etc/passwd"}, grpc.StatusCode.INVALID_ARGUMENT, "not a mesh key"),
])
def test_bad_observations_are_refused_with_a_reason(stack: Stack, kw: dict[str, Any], code: grpc.StatusCode,
                                                    needle: str) -> None:
    with pytest.raises(grpc.RpcError) as e:
        stack.predict(stack.obs(**kw))
    assert e.value.code() == code and needle in (e.value.details() or "")


def test_a_call_without_a_deadline_is_refused(stack: Stack) -> None:
    with pytest.raises(grpc.RpcError) as e:
        stack.predict(stack.obs(), timeout=None)
    assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT and "deadline" in (e.value.details() or "")


def test_stream_actions_answers_each_observation_in_order(stack: Stack) -> None:
    def observations() -> Iterator[policy_pb2.PolicyObservation]:
        for k in range(6):
            yield stack.obs(step_index=k, timestamp=float(k), seed=k)
            time.sleep(0.05)

    chunks = list(stack.stub.StreamActions(observations(), timeout=60))
    steps = [c.step_index for c in chunks]
    assert steps == sorted(steps) and steps[-1] == 5 and len(chunks) >= 2
    assert all(c.observation_timestamp == float(c.step_index) for c in chunks)


def test_stream_actions_ends_with_invalid_argument_on_a_bad_observation(stack: Stack) -> None:
    with pytest.raises(grpc.RpcError) as e:
        list(stack.stub.StreamActions(iter([stack.obs(), stack.obs(verb="juggle")]), timeout=30))
    assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT


def test_http_mirror(stack: Stack) -> None:
    url = f"http://127.0.0.1:{stack.http_port}/policy/predict"
    body = {"relative_pose": [POSE[:9], POSE[9:]], "verb": "pour", "object_mesh_key": stack.keys["cup"],
            "actor_mesh_key": stack.keys["kettle"], "step_index": 9}
    r = httpx.post(url, json=body, timeout=60)
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["step_index"] == 9 and len(out["poses"]) == SMALL.horizon and len(out["poses"][0]) == 9
    r = httpx.post(url, json={**body, "verb": "juggle"}, timeout=20)
    assert r.status_code == 422 and "unknown verb" in r.json()["detail"]
    r = httpx.post(url, json={**body, "object_mesh_key": "e" * 64}, timeout=20)
    assert r.status_code == 404 and "e" * 64 in r.json()["detail"]
    for field in ("seed", "step_index"):  # the wire's uint64: a larger number is refused, not a 500
        r = httpx.post(url, json={**body, field: 2**64}, timeout=20)
        assert r.status_code == 422 and field in r.text, r.text
    r = httpx.post(url, content=b'{"relative_pose": [[NaN]], "verb": "grasp", "object_mesh_key": "x"}',
                   headers={"content-type": "application/json"}, timeout=20)
    assert r.status_code == 422
    assert httpx.get(f"http://127.0.0.1:{stack.http_port}/readyz", timeout=5).status_code == 200


def _ghost_read(client: redis.Redis, consumer: str) -> list[tuple[bytes, dict[bytes, bytes]]]:
    """A consumer that takes entries and never answers: a worker that died holding them."""
    got: Any = client.xreadgroup(GROUP, consumer, {STREAM: ">"}, count=16, block=5000)
    return [e for _, entries in got or [] for e in entries]


def test_entries_of_a_dead_worker_are_redone_and_a_duplicate_reply_is_dropped(stack: Stack) -> None:
    client = redis.Redis.from_url(stack.redis.url)
    ensure_group(client)
    worker = stack.workers.pop()
    worker.kill()  # SIGKILL: no worker reads the stream now
    worker.wait(10)
    future = stack.stub.Predict.future(policy_pb2.PredictRequest(observation=stack.obs(seed=11)), timeout=60)
    taken = _ghost_read(client, "ghost")
    assert len(taken) == 1
    stack.workers.append(start_module("services.policy.worker", stack.env, stack.tmp / "worker1.log"))
    chunk = future.result()  # the new worker reclaimed the ghost's entry after claim_idle_ms
    assert chunk.horizon == SMALL.horizon
    # the ghost wakes up and answers too: the front-end drops its reply, the caller saw one answer
    q = policy_pb2.QueuedRequest.FromString(taken[0][1][b"request"])
    assert q.reply_to.startswith(REPLIES)
    dup = policy_pb2.WorkerReply(request_id=q.request_id, chunk=chunk)
    client.xadd(q.reply_to, {b"reply": dup.SerializeToString()})
    assert stack.predict(stack.obs()).horizon == SMALL.horizon
    pending: Any = client.xpending(STREAM, GROUP)
    assert pending["pending"] == 0


def test_an_entry_delivered_too_often_goes_to_the_dead_letter_stream(stack: Stack) -> None:
    client = redis.Redis.from_url(stack.redis.url)
    dead_before = client.xlen(DEAD)
    worker = stack.workers.pop()
    worker.kill()
    worker.wait(10)
    future = stack.stub.Predict.future(policy_pb2.PredictRequest(observation=stack.obs(seed=12)), timeout=60)
    assert len(_ghost_read(client, "ghost")) == 1
    time.sleep(0.9)
    client.xautoclaim(STREAM, GROUP, "ghost2", 800, "0-0")  # delivered twice now, answered never
    stack.workers.append(start_module("services.policy.worker", stack.env, stack.tmp / "worker2.log"))
    with pytest.raises(grpc.RpcError) as e:
        future.result()
    assert e.value.code() == grpc.StatusCode.INTERNAL and "dead-lettered" in (e.value.details() or "")
    assert client.xlen(DEAD) == dead_before + 1
    assert stack.predict(stack.obs(), timeout=60).horizon == SMALL.horizon  # the worker is fine


def test_a_request_the_worker_fails_on_is_dead_lettered_and_the_worker_lives(stack: Stack) -> None:
    client = redis.Redis.from_url(stack.redis.url)
    broken = "b" * 64
    MeshStore(ByteStore(stack.redis.url)).put(broken, b"this is not a mesh", "obj")
    dead_before = client.xlen(DEAD)
    with pytest.raises(grpc.RpcError) as e:
        stack.predict(stack.obs(object_mesh_key=broken), timeout=60)
    assert e.value.code() == grpc.StatusCode.INTERNAL and "policy failed" in (e.value.details() or "")
    assert client.xlen(DEAD) == dead_before + 1
    assert stack.predict(stack.obs()).horizon == SMALL.horizon


def test_redis_restarting_fails_calls_cleanly_and_service_comes_back(stack: Stack) -> None:
    stack.redis.stop()
    t0 = time.monotonic()
    with pytest.raises(grpc.RpcError) as e:
        stack.predict(stack.obs(), timeout=3)
    assert e.value.code() in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED)
    assert time.monotonic() - t0 < 5  # no hang past the deadline
    stack.redis.start()  # a fresh Redis: no stream, no group, no meshes
    stack.store_meshes()
    result: list[policy_pb2.ActionChunk] = []

    def retry() -> bool:
        try:
            result.append(stack.predict(stack.obs(), timeout=5))
            return True
        except grpc.RpcError:
            return False

    wait_for(retry, 60, "the service did not come back after Redis restarted")
    assert result[0].horizon == SMALL.horizon


def test_a_call_fails_soon_when_no_worker_is_left_and_names_them(stack: Stack) -> None:
    """A front-end of its own at the default `no_worker_s` (2 s): once its only worker is killed, a call fails
    UNAVAILABLE about 2 s after the worker's last sign of life, not at its deadline; a new worker serves again."""
    env = {**stack.env, "FUNCANON_GRPC_PORT": str(free_port()), "FUNCANON_PORT": str(free_port()),
           "FUNCANON_NO_WORKER_S": "2"}
    frontend = start_module("services.policy", env, stack.tmp / "frontend-soon.log")
    channel = grpc.insecure_channel(f"127.0.0.1:{env['FUNCANON_GRPC_PORT']}")
    stub = policy_pb2_grpc.PolicyServiceStub(channel)
    try:
        def answers() -> bool:
            try:
                return stub.Predict(policy_pb2.PredictRequest(observation=stack.obs()), timeout=5).horizon > 0
            except grpc.RpcError:
                return False

        wait_for(answers, 60, "the second front-end did not answer")
        for worker in stack.workers:
            worker.kill()
            worker.wait(10)
        stack.workers.clear()
        killed = time.monotonic()
        with pytest.raises(grpc.RpcError) as e:
            stub.Predict(policy_pb2.PredictRequest(observation=stack.obs(seed=21)), timeout=30)
        took = time.monotonic() - killed
        assert e.value.code() == grpc.StatusCode.UNAVAILABLE and "no policy worker is alive" in (e.value.details()
                                                                                              or "")
        assert took < 4.0, took  # not the 30 s deadline
    finally:
        channel.close()
        frontend.terminate()
        frontend.wait(15)
        stack.workers.append(start_module("services.policy.worker", stack.env, stack.tmp / "worker-back.log"))
    assert stack.predict(stack.obs(), timeout=60).horizon == SMALL.horizon


def test_health_and_reflection(stack: Stack) -> None:
    from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc

    health = health_pb2_grpc.HealthStub(stack.channel)
    name = "funcanon.v1.PolicyService"
    assert health.Check(health_pb2.HealthCheckRequest(service=name), timeout=5).status == \
        health_pb2.HealthCheckResponse.SERVING
    stub = reflection_pb2_grpc.ServerReflectionStub(stack.channel)
    replies = stub.ServerReflectionInfo(iter([reflection_pb2.ServerReflectionRequest(list_services="")]), timeout=5)
    names = {s.name for r in replies for s in r.list_services_response.service}
    assert name in names


def test_sigterm_drains_calls_in_flight(stack: Stack) -> None:
    worker = stack.workers[0]
    worker.send_signal(signal.SIGSTOP)  # requests wait in the queue while the front-end is told to stop
    try:
        futures = [stack.stub.Predict.future(policy_pb2.PredictRequest(observation=stack.obs(seed=k)), timeout=30)
                   for k in range(8)]
        time.sleep(0.3)
        stack.frontend.terminate()
        time.sleep(0.5)
        assert stack.frontend.poll() is None  # still up: it waits for the calls in flight
    finally:
        worker.send_signal(signal.SIGCONT)
    assert len([f.result() for f in futures]) == 8
    assert stack.frontend.wait(20) == 0
    with pytest.raises(grpc.RpcError):  # and then it is gone
        stack.predict(stack.obs(), timeout=2)
