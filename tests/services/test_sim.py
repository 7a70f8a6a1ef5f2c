"""The sim service over real sockets: gRPC (with health and reflection) and its HTTP mirror, on one pool."""

from __future__ import annotations

import time
from collections.abc import Iterator

import grpc
import httpx
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc

from funcanon.sim.session import SessionPool
from services.gen.funcanon.v1 import sim_pb2, sim_pb2_grpc
from services.sim.app import create_app
from services.sim.grpc_server import serve
from services.sim.settings import SimSettings
from tests.servers import serve as serve_http

DOWN = [1.0, 0.0, 0.0, 0.0]


@pytest.fixture(scope="module")
def pool() -> Iterator[SessionPool]:
    p = SessionPool(max_sessions=4, idle_timeout_s=60)
    yield p
    p.close_all()


@pytest.fixture(scope="module")
def stub(pool: SessionPool) -> Iterator[tuple[sim_pb2_grpc.SimServiceStub, grpc.Channel]]:
    server, port = serve(pool, "127.0.0.1", 0)
    channel = grpc.insecure_channel(f"127.0.0.1:{port}")
    yield sim_pb2_grpc.SimServiceStub(channel), channel
    channel.close()
    server.stop(grace=1).wait()


def test_grpc_episode_reset_command_step_success_render(stub: tuple[sim_pb2_grpc.SimServiceStub, grpc.Channel]
                                                        ) -> None:
    sim, _ = stub
    obs = sim.Reset(sim_pb2.ResetRequest(task="put_in", level="pose", seed=3), timeout=30)
    assert obs.session_id and {o.role for o in obs.objects} == {"object", "receptacle"}
    sid = obs.session_id
    res = sim.CommandPose(sim_pb2.CommandPoseRequest(session_id=sid, target=sim_pb2.Pose(
        position=[0.05, 0.0, 0.3], quat_xyzw=DOWN)), timeout=10)
    assert res.ik_residual < 0.01
    after = sim.Step(sim_pb2.StepRequest(session_id=sid, steps=240), timeout=30)
    assert after.step == obs.step + 240 and abs(after.ee.position[2] - 0.3) < 0.02
    done = sim.Success(sim_pb2.SessionRequest(session_id=sid), timeout=10)
    assert list(done.subtask_success) == [False, False] and done.shortfall.endswith("was never held")
    png = sim.Render(sim_pb2.RenderRequest(session_id=sid, width=64, height=48), timeout=30).png
    assert png.startswith(b"\x89PNG")
    sim.Close(sim_pb2.SessionRequest(session_id=sid), timeout=10)


def test_grpc_reset_with_the_categories_an_instruction_names(stub: tuple[sim_pb2_grpc.SimServiceStub, grpc.Channel]
                                                             ) -> None:
    sim, _ = stub
    obs = sim.Reset(sim_pb2.ResetRequest(task="pour", seed=1, categories={"actor": "kettle", "target": "cup"}),
                    timeout=30)
    assert {(o.role, o.category) for o in obs.objects} == {("actor", "kettle"), ("target", "cup")}
    sim.Close(sim_pb2.SessionRequest(session_id=obs.session_id), timeout=10)


def test_grpc_bad_requests_get_codes_not_crashes(stub: tuple[sim_pb2_grpc.SimServiceStub, grpc.Channel]) -> None:
    sim, channel = stub
    with pytest.raises(grpc.RpcError) as e:
        sim.Reset(sim_pb2.ResetRequest(task="juggle"), timeout=10)
    assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT and "unknown task" in (e.value.details() or "")
    for categories, message in (({"actor": "spaceship"}, "unknown category"), ({"pilot": "kettle"}, "no role pilot")):
        with pytest.raises(grpc.RpcError) as e:
            sim.Reset(sim_pb2.ResetRequest(task="pour", categories=categories), timeout=10)
        assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT and message in (e.value.details() or "")
    with pytest.raises(grpc.RpcError) as e:
        sim.Observe(sim_pb2.SessionRequest(session_id="nope"), timeout=10)
    assert e.value.code() == grpc.StatusCode.NOT_FOUND
    sid = sim.Reset(sim_pb2.ResetRequest(task="pour"), timeout=30).session_id
    for pose in (sim_pb2.Pose(position=[float("nan"), 0, 0.3], quat_xyzw=DOWN),
                 sim_pb2.Pose(position=[0, 0], quat_xyzw=DOWN),
                 sim_pb2.Pose(position=[0, 0, 0.3], quat_xyzw=[0] * 4),
                 sim_pb2.Pose(position=[1e308, 1e308, 1e308], quat_xyzw=DOWN)):  # a bug fixed: the IK never returned
        with pytest.raises(grpc.RpcError) as e:
            sim.CommandPose(sim_pb2.CommandPoseRequest(session_id=sid, target=pose), timeout=10)
        assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    with pytest.raises(grpc.RpcError) as e:
        sim.Step(sim_pb2.StepRequest(session_id=sid, steps=10**6), timeout=10)
    assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert sim.Observe(sim_pb2.SessionRequest(session_id=sid), timeout=10).session_id == sid  # still serving
    health = health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(service="funcanon.v1.SimService"),
                                                       timeout=5)
    assert health.status == health_pb2.HealthCheckResponse.SERVING
    sim.Close(sim_pb2.SessionRequest(session_id=sid), timeout=10)


def test_http_mirror(pool: SessionPool) -> None:
    with serve_http(create_app(SimSettings(), pool)) as url:
        r = httpx.post(url + "/sessions", json={"task": "water", "seed": 2}, timeout=60)
        assert r.status_code == 201
        sid = r.json()["session_id"]
        assert {o["role"] for o in r.json()["objects"]} == {"actor", "target"}
        r = httpx.post(f"{url}/sessions/{sid}/pose", json={"position": [0.0, 0.1, 0.35]}, timeout=10)
        assert r.status_code == 200 and r.json()["ik_residual"] < 0.01
        r = httpx.post(f"{url}/sessions/{sid}/step", json={"steps": 120}, timeout=30)
        assert r.status_code == 200 and r.json()["step"] > 0
        done = httpx.get(f"{url}/sessions/{sid}/success", timeout=10).json()
        assert done["success"] is False and done["subtask_success"] == [False, False]
        assert done["shortfall"].endswith("was never held")
        png = httpx.get(f"{url}/sessions/{sid}/render.png?width=64&height=48", timeout=30)
        assert png.status_code == 200 and png.content.startswith(b"\x89PNG")
        bad = httpx.post(f"{url}/sessions/{sid}/pose", content=b'{"position": [NaN, 0, 0.3]}',
                         headers={"content-type": "application/json"}, timeout=10)
        assert bad.status_code == 422 and "finite" in bad.json()["detail"]
        t0 = time.monotonic()  # a bug fixed: a finite but huge target froze the sim in PyBullet's IK for good
        far = httpx.post(f"{url}/sessions/{sid}/pose", json={"position": [1e308, 1e308, 1e308]}, timeout=10)
        assert far.status_code == 422 and "beyond the arm's reach" in far.json()["detail"]
        assert time.monotonic() - t0 < 1.0 and httpx.get(url + "/healthz", timeout=5).status_code == 200
        assert httpx.post(url + "/sessions", json={"task": "juggle"}, timeout=10).status_code == 422
        for seed in (-1, 2**31):  # the seeds gRPC's int32 carries, over HTTP too
            r = httpx.post(url + "/sessions", json={"task": "pour", "seed": seed}, timeout=10)
            assert r.status_code == 422 and "seed" in r.text, r.text
        assert httpx.get(url + "/sessions/nope", timeout=10).status_code == 404
        assert httpx.delete(f"{url}/sessions/{sid}", timeout=10).status_code == 204
        assert httpx.delete(f"{url}/sessions/{sid}", timeout=10).status_code == 404
