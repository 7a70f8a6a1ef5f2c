"""Keys and roles over real HTTP and gRPC servers: a client key, an operator key, no key; default-deny where a
service has no keys; health checking open, reflection and every service call keyed."""

from __future__ import annotations

import asyncio
import json
import threading
from collections.abc import Iterator

import grpc
import httpx
import pytest
from fastapi import Request
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc
from pydantic import SecretStr

from funcanon.sim.session import SessionPool
from services.common.app import create_service_app, require_operator
from services.common.auth import AioKeyInterceptor, Keys, keyed_channel
from services.common.grpc_setup import KEEPALIVE, add_health_and_reflection
from services.common.settings import ServiceSettings
from services.gateway.app import create_app as gateway_app
from services.gateway.settings import GatewaySettings
from services.gen.funcanon.v1 import sim_pb2, sim_pb2_grpc
from services.sim.grpc_server import serve as serve_sim
from tests.servers import serve

CLIENT, OPERATOR = "client-key-0123", "operator-key-4567"
KEYED = {"client_key": SecretStr(CLIENT), "operator_key": SecretStr(OPERATOR), "auth": "on"}


def bearer(key: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {key}"}


def test_roles_come_from_the_key_compared_whole() -> None:
    keys = Keys(CLIENT, OPERATOR)
    assert keys.role(OPERATOR) == "operator" and keys.role(CLIENT) == "client"
    assert keys.role("") is None and keys.role(CLIENT[:-1]) is None and keys.role(CLIENT + "x") is None
    assert Keys(None, None, enabled=False).role("") == "operator"  # FUNCANON_AUTH=off
    assert Keys(CLIENT, OPERATOR).outgoing() == CLIENT  # a service calls the others with the least that serves
    assert Keys(None, OPERATOR).outgoing() == OPERATOR


def _app(settings: ServiceSettings):  # type: ignore[no-untyped-def]
    app = create_service_app("probe", settings)

    @app.get("/thing")
    def thing() -> dict[str, int]:
        return {"n": 1}

    @app.post("/arm")
    def arm(request: Request) -> dict[str, bool]:
        require_operator(request, "moving the arm")
        return {"moved": True}

    return app


def test_http_keys_and_roles() -> None:
    with serve(_app(ServiceSettings(**KEYED))) as url:
        r = httpx.get(url + "/thing")
        assert r.status_code == 401 and "key" in r.json()["detail"] and r.headers["www-authenticate"] == "Bearer"
        assert httpx.get(url + "/thing", headers={"X-API-Key": "wrong"}).status_code == 401
        assert httpx.get(url + "/thing", headers={"X-API-Key": CLIENT}).json() == {"n": 1}
        assert httpx.get(url + "/thing", headers=bearer(OPERATOR)).status_code == 200
        assert httpx.get(url + "/metrics").status_code == 401
        assert httpx.get(url + "/metrics", headers=bearer(CLIENT)).status_code == 200
        r = httpx.post(url + "/arm", headers=bearer(CLIENT))
        assert r.status_code == 403 and "operator key" in r.json()["detail"]
        assert httpx.post(url + "/arm", headers=bearer(OPERATOR)).json() == {"moved": True}
        assert httpx.get(url + "/healthz").status_code == 200 and httpx.get(url + "/readyz").status_code == 200


def test_openapi_declares_the_keys_and_leaves_the_probes_open() -> None:
    with serve(_app(ServiceSettings(**KEYED))) as url:
        schema = httpx.get(url + "/openapi.json", headers=bearer(CLIENT)).json()
    assert set(schema["components"]["securitySchemes"]) == {"bearer", "apiKey"}
    assert schema["security"] == [{"bearer": []}, {"apiKey": []}]
    assert schema["paths"]["/healthz"]["get"]["security"] == []
    assert "security" not in schema["paths"]["/thing"]["get"]  # the document's default: a key


def test_a_service_without_keys_serves_only_its_probes_and_says_why(capsys: pytest.CaptureFixture[str]) -> None:
    app = _app(ServiceSettings(auth="on"))
    line = json.loads(next(x for x in capsys.readouterr().out.splitlines() if "funcanon.auth" in x))
    assert line["level"] == "error" and "FUNCANON_CLIENT_KEY" in line["msg"]  # the log says why
    with serve(app) as url:
        r = httpx.get(url + "/thing", headers=bearer("anything"))
        assert r.status_code == 503 and "no keys" in r.json()["detail"]
        assert httpx.get(url + "/healthz").status_code == 200
        ready = httpx.get(url + "/readyz")
        assert ready.status_code == 503 and ready.json()["checks"]["keys"] is False


def test_auth_off_is_open_and_warns(capsys: pytest.CaptureFixture[str]) -> None:
    app = _app(ServiceSettings(auth="off"))
    line = json.loads(next(x for x in capsys.readouterr().out.splitlines() if "funcanon.auth" in x))
    assert line["level"] == "warning" and "FUNCANON_AUTH=off" in line["msg"]
    with serve(app) as url:
        assert httpx.post(url + "/arm").json() == {"moved": True}


def test_the_settings_read_the_keys_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FUNCANON_CLIENT_KEY", "c")
    monkeypatch.setenv("FUNCANON_OPERATOR_KEY", "o")
    monkeypatch.setenv("FUNCANON_AUTH", "on")
    keys = Keys.of(ServiceSettings())
    assert (keys.client, keys.operator, keys.enabled) == ("c", "o", True)
    monkeypatch.setenv("FUNCANON_AUTH", "maybe")
    with pytest.raises(ValueError, match="auth"):
        ServiceSettings()


def test_the_gateway_s_real_robot_and_e_stop_reset_need_the_operator() -> None:
    with serve(gateway_app(GatewaySettings(**KEYED, decomposer_url="http://127.0.0.1:9"))) as url:
        franka = {"instruction": "grasp the mug", "driver": "franka",
                  "scene": [{"name": "mug", "category": "mug", "mesh_key": "0" * 64,
                             "pose": {"position": [0.5, 0, 0], "quat_xyzw": [0, 0, 0, 1]}}]}
        assert httpx.post(url + "/tasks", json=franka).status_code == 401
        r = httpx.post(url + "/tasks", json=franka, headers=bearer(CLIENT))
        assert r.status_code == 403 and "operator" in r.json()["detail"]
        r = httpx.post(url + "/tasks", json=franka, headers=bearer(OPERATOR))
        assert r.status_code == 503  # let through: the decomposer (none at port 9) is out of reach
        assert httpx.post(url + "/estop/reset").status_code == 401
        assert httpx.post(url + "/estop", headers=bearer(CLIENT)).json() == {"estop": True}  # anyone keyed stops it
        assert httpx.post(url + "/estop/reset", headers=bearer(CLIENT)).status_code == 403
        assert httpx.post(url + "/estop/reset", headers=bearer(OPERATOR)).json() == {"estop": False}


@pytest.fixture(scope="module")
def sim_server() -> Iterator[str]:
    pool = SessionPool(2, 60.0)
    server, port = serve_sim(pool, "127.0.0.1", 0, 2, Keys(CLIENT, OPERATOR))
    yield f"127.0.0.1:{port}"
    server.stop(0).wait()


def test_grpc_calls_need_a_key_and_health_checking_does_not(sim_server: str) -> None:
    with grpc.insecure_channel(sim_server) as channel:
        health = health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(), timeout=5)
        assert health.status == health_pb2.HealthCheckResponse.SERVING
        with pytest.raises(grpc.RpcError) as e:
            sim_pb2_grpc.SimServiceStub(channel).Reset(sim_pb2.ResetRequest(task="pour"), timeout=5)
        assert e.value.code() == grpc.StatusCode.UNAUTHENTICATED
        with pytest.raises(grpc.RpcError) as e:  # reflection too: what the server offers is not for anyone
            list(reflection_pb2_grpc.ServerReflectionStub(channel).ServerReflectionInfo(
                iter([reflection_pb2.ServerReflectionRequest(list_services="")]), timeout=5))
        assert e.value.code() == grpc.StatusCode.UNAUTHENTICATED
    with keyed_channel(sim_server, "wrong", KEEPALIVE) as channel, pytest.raises(grpc.RpcError) as e:
        sim_pb2_grpc.SimServiceStub(channel).Close(sim_pb2.SessionRequest(session_id="none"), timeout=5)
    assert e.value.code() == grpc.StatusCode.UNAUTHENTICATED
    with keyed_channel(sim_server, CLIENT, KEEPALIVE) as channel:
        with pytest.raises(grpc.RpcError) as e:  # past the key: the sim's own answer
            sim_pb2_grpc.SimServiceStub(channel).Close(sim_pb2.SessionRequest(session_id="none"), timeout=5)
        assert e.value.code() == grpc.StatusCode.NOT_FOUND
        answers = list(reflection_pb2_grpc.ServerReflectionStub(channel).ServerReflectionInfo(
            iter([reflection_pb2.ServerReflectionRequest(list_services="")]), timeout=5))
        assert any(s.name == "funcanon.v1.SimService" for s in answers[0].list_services_response.service)


def test_a_grpc_server_without_keys_is_unavailable_but_healthy() -> None:
    server, port = serve_sim(SessionPool(1, 60.0), "127.0.0.1", 0, 1, Keys())
    try:
        with keyed_channel(f"127.0.0.1:{port}", "any", KEEPALIVE) as channel:
            with pytest.raises(grpc.RpcError) as e:
                sim_pb2_grpc.SimServiceStub(channel).Close(sim_pb2.SessionRequest(session_id="x"), timeout=5)
            assert e.value.code() == grpc.StatusCode.UNAVAILABLE and "no keys" in (e.value.details() or "")
            health = health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(), timeout=5)
            assert health.status == health_pb2.HealthCheckResponse.SERVING
    finally:
        server.stop(0).wait()


def test_the_asyncio_servers_check_keys_the_same_way() -> None:
    """The policy front-end's kind of server: health open; reflection (a stream) keyed."""
    port_box: list[int] = []
    started, stop = threading.Event(), threading.Event()

    async def run() -> None:
        server = grpc.aio.server(interceptors=[AioKeyInterceptor(Keys(CLIENT, OPERATOR))])
        health = add_health_and_reflection(server, [], aio=True)
        port_box.append(server.add_insecure_port("127.0.0.1:0"))
        await server.start()
        await health.set("", health_pb2.HealthCheckResponse.SERVING)
        started.set()
        while not stop.is_set():
            await asyncio.sleep(0.02)
        await server.stop(0)

    thread = threading.Thread(target=lambda: asyncio.run(run()), daemon=True)
    thread.start()
    assert started.wait(10)
    target = f"127.0.0.1:{port_box[0]}"
    request = [reflection_pb2.ServerReflectionRequest(list_services="")]
    try:
        with grpc.insecure_channel(target) as channel:
            assert health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(), timeout=5).status == 1
            with pytest.raises(grpc.RpcError) as e:
                list(reflection_pb2_grpc.ServerReflectionStub(channel).ServerReflectionInfo(iter(request), timeout=5))
            assert e.value.code() == grpc.StatusCode.UNAUTHENTICATED
        with keyed_channel(target, OPERATOR, KEEPALIVE) as channel:
            answers = list(reflection_pb2_grpc.ServerReflectionStub(channel).ServerReflectionInfo(iter(request),
                                                                                                   timeout=5))
            assert answers and answers[0].list_services_response.service
    finally:
        stop.set()
        thread.join(10)
