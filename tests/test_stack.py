"""End to end: `funcanon stack up`'s launcher starts Redis and every service of docker-compose.yml on loopback
(ports shifted so a developer's own stack is left alone); the gateway runs a pour over the services in the
sim; the launcher agrees with the compose file; bad requests, cancel and the e-stop; a policy worker killed in
the middle of a task never leaves it stuck."""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import grpc
import httpx
import numpy as np
import pytest
import schemathesis
import yaml

from bench import gateway as bench
from funcanon.policy.config import DEFAULT_CKPT
from services.common.auth import keyed_channel
from services.common.grpc_setup import KEEPALIVE
from services.common.processes import ROOT
from services.gen.funcanon.v1 import policy_pb2, policy_pb2_grpc, sim_pb2, sim_pb2_grpc
from services.stack import COMPOSE, Service, down, load, new_keys, status, up, wait_healthy
from tests.servers import assert_no_server_errors, franky_sim, franky_sim_address

OFFSET = 11000 + os.getpid() % 2000  # the compose ports + OFFSET stay under 65536
POUR = {"instruction": "pour water from the kettle into the cup", "sim": {"seed": 5}}  # the sim sets the scene up
# the fault tests interrupt a step under way: on the mug the default policy's grasp runs for seconds, where on the
# kettle it can fail within one, before the e-stop, the cancel or the kill lands
LONG_POUR = {"instruction": "pour water from the mug into the bowl", "sim": {"seed": 5}}
IN_FRONT = {"position": [0.6, 0.0, 0.0], "quat_xyzw": [0, 0, 0, 1]}  # a registered pose in front of the arm
ARM = franky_sim_address(salt=1)  # where the stack's gateway finds the Franka (franky-sim, started when needed)
KEYS = new_keys()  # the stack runs with keys, as `funcanon stack up` starts it
CLIENT, OPERATOR = bench.key_headers(KEYS), bench.key_headers(KEYS, "operator")


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, list[Service], Path]]:
    state = tmp_path_factory.mktemp("stack")
    services = load(port_offset=OFFSET, scale={"policy-worker": 2},
                    environ={**{k: v for k, v in os.environ.items() if k != "FUNCANON_AUTH"}, **KEYS,
                             "FUNCANON_FRANKA_HOST": ARM, "FUNCANON_FRANKA_REALTIME_IGNORE": "true",
                             "FUNCANON_FRANKA_DYNAMICS_FACTOR": "0.3"})
    up(services, state, log=lambda _: None)
    gateway = next(s for s in services if s.name == "gateway")
    yield f"http://127.0.0.1:{gateway.ports[0]}", services, state
    down(state, log=lambda _: None)


def run_task(url: str, body: dict[str, Any], during: Any = None, headers: dict[str, str] = CLIENT) -> dict[str, Any]:
    return bench.run_task(url, body, during, timeout_s=150, headers=headers)[0]


def test_the_launcher_follows_the_compose_file() -> None:
    data = yaml.safe_load(COMPOSE.read_text())
    services = load(port_offset=100)
    names = [s.name for s in services]
    assert set(names) == set(data["services"])
    for s in services:  # every dependency starts first
        assert all(names.index(d) < names.index(s.name) for d in s.depends_on)
        spec = data["services"][s.name]
        declared = [*spec.get("ports", []), *spec.get("expose", [])]  # published, or on the stack's network only
        assert s.ports == [int(str(p).split(":")[-1]) + 100 for p in declared]
        assert s.command[:2] == [str(c) for c in spec["command"]][:2]
        for key in (spec.get("environment") or {}):
            assert key in s.env
        assert not any("redis:6379" in v or "//aligner:" in v for v in s.env.values())  # pointed at loopback
    served = {s.env["FUNCANON_CKPT"] for s in services if s.name in ("policy", "policy-worker")}
    assert len(served) == 1 and (ROOT / served.pop()).resolve() == DEFAULT_CKPT  # front-end and workers: one checkpoint
    gateway = next(s for s in services if s.name == "gateway")
    assert gateway.env["FUNCANON_POLICY_TARGET"] == "127.0.0.1:50151"
    assert gateway.env["FUNCANON_PORT"] == "8105"


SYSTEM_FAULTS = ("watchdog", "service at", "driver failed", "could not be reached", "internal error", "no chunk",
                 "not held", "names an object")


def policy_miss(failure: str | None) -> bool:
    """A task the policy failed (a grasp that slipped, a step past its time limit, too little water), as
    against the system failing it."""
    return failure is not None and not any(f in failure for f in SYSTEM_FAULTS) and (
        failure.startswith("the task's success check failed in the sim: ") or failure.startswith("step "))


POLICY_SEEDS = 10  # pours tried, policy_seed 0, 1, ...: the stack's policy pours seed 5's scene 3-5 times in 10


def test_a_pour_runs_over_the_services_in_the_sim_and_succeeds(stack: tuple[str, list[Service], Path]) -> None:
    """The whole path works: plan, frames, chunks, commands, the sim's verdict, and the kettle's water ends in the
    cup. Whether one pour succeeds is the policy's doing (its sampling noise, and the control loop's real time),
    so the task is posted again with the next policy_seed until it does, at most POLICY_SEEDS times (at 4 in 10,
    bench/results/gateway/, 10 misses in a row come about 1 time in 160); every miss must be the policy's, with its
    reason."""
    url, _, state = stack
    for policy_seed in range(POLICY_SEEDS):
        task = run_task(url, {**POUR, "policy_seed": policy_seed})
        assert task["policy_seed"] == policy_seed
        assert [(s["action"], s["object"]) for s in task["plan"]] == [("grasp", "kettle"), ("pour", "cup")]
        scene = next(e for e in task["events"] if e["event"] == "plan")["scene"]
        assert sorted(scene.values()) == ["cup", "kettle"]
        assert task["status"] == "succeeded" or policy_miss(task["failure"]), task["failure"]
        done = [e for e in task["events"] if e["event"] == "step_done"]
        assert done and all(e["chunks"] >= 1 for e in done)
        loop = next(e for e in task["events"] if e["event"] == "loop")
        assert loop["command_rate_hz"] > 50 and loop["watchdog_hold_ms"] is None
        assert loop["scheduling"].startswith(("SCHED_FIFO priority 10", "normal scheduling"))  # it says which
        # the gateway never sends a malformed command; a refusal can only be the policy's target out of the
        # workspace or out of reach, which the safety layer is there to catch (one run in about twenty has one)
        refusals = {k: v for k, v in loop["safety"].items() if k in ("invalid", "estop", "workspace", "unreachable")}
        assert loop["refused"] == sum(refusals.values()) and not refusals.get("invalid") and not refusals.get("estop")
        assert all(all(status(state)["services"][n]["alive"]) for n in ("gateway", "sim", "policy"))
        if task["status"] == "succeeded":
            break
    assert task["status"] == "succeeded", f"{POLICY_SEEDS} pours missed, the last: {task['failure']}"
    assert task["subtask_success"] == [True, True] and len(done) == 2


def test_bad_requests_get_a_reason(stack: tuple[str, list[Service], Path]) -> None:
    url, _, _ = stack
    for body, code, needle in [({"instruction": ""}, 422, "instruction"),
                               ({"instruction": "pour", "driver": "magic"}, 422, "driver"),
                               ({**POUR, "driver": "franka"}, 422, "scene"),  # a real arm needs the poses
                               ({**POUR, "driver": "franka", "scene": [{"name": "kettle", "category": "kettle",
                                                                       "mesh_key": "0" * 64}]}, 422, "pose"),
                               ({**POUR, "sim": {"level": "galaxy"}}, 422, "level"),
                               ({**POUR, "policy_seed": -1}, 422, "policy_seed"),
                               *[({**POUR, "driver": "franka", "scene": [{"name": "kettle", "category": "kettle",
                                                                         **mesh, "pose": IN_FRONT}]}, 422, needle)
                                 for mesh, needle in [({}, "mesh_key or the mesh file"),
                                                      ({"mesh": "not base64!", "mesh_format": "obj"}, "base64"),
                                                      ({"mesh": "aGk="}, "mesh_format is needed"),
                                                      ({"mesh": "aGk=", "mesh_format": "dwg"}, "mesh_format"),
                                                      ({"mesh": "aGk=", "mesh_format": "obj"}, "does not load")]]]:
        r = httpx.post(url + "/tasks", json=body, timeout=10, headers=OPERATOR)
        assert r.status_code == code and needle in r.text, (body, r.text)
    assert httpx.get(url + "/tasks/nope", timeout=10, headers=CLIENT).status_code == 404
    task = run_task(url, {"instruction": "pour water from the dolomiti bear into the cup", "policy_seed": 7})
    assert task["status"] == "failed" and "dolomiti bear" in task["failure"]  # no such object in the sim
    assert task["policy_seed"] == 7  # given back, to repeat the run


HTTP_SERVICES = ("decomposer", "aligner", "policy", "sim", "gateway")  # each one's first port is its HTTP API


def _http(services: list[Service], name: str) -> str:
    return f"http://127.0.0.1:{next(s for s in services if s.name == name).ports[0]}"


def test_nothing_but_the_probes_answers_without_a_key(stack: tuple[str, list[Service], Path]) -> None:
    """Every operation of every service's OpenAPI is 401 without a key (its probes 200), and every gRPC service
    call UNAUTHENTICATED; with the client key the same calls go through."""
    _, services, _ = stack
    for name in HTTP_SERVICES:
        base = _http(services, name)
        assert httpx.get(base + "/openapi.json", timeout=10).status_code == 401
        schema = httpx.get(base + "/openapi.json", timeout=10, headers=CLIENT).json()
        assert "bearer" in schema["components"]["securitySchemes"]
        for path, ops in schema["paths"].items():
            for method in ops:
                r = httpx.request(method, base + path.replace("{", "").replace("}", ""), timeout=10)
                assert r.status_code == (200 if path in ("/healthz", "/readyz") else 401), (name, method, path)
    for name, stub, call, request in [
            ("policy", policy_pb2_grpc.PolicyServiceStub, "Info", policy_pb2.InfoRequest()),
            ("policy", policy_pb2_grpc.PolicyServiceStub, "Predict", policy_pb2.PredictRequest()),
            ("sim", sim_pb2_grpc.SimServiceStub, "Reset", sim_pb2.ResetRequest(task="pour")),
            ("sim", sim_pb2_grpc.SimServiceStub, "Step", sim_pb2.StepRequest(session_id="any", steps=1))]:
        target = f"127.0.0.1:{next(s for s in services if s.name == name).ports[1]}"
        with grpc.insecure_channel(target) as channel, pytest.raises(grpc.RpcError) as e:
            getattr(stub(channel), call)(request, timeout=10)
        assert e.value.code() == grpc.StatusCode.UNAUTHENTICATED, (name, call)
    policy = next(s for s in services if s.name == "policy")
    with keyed_channel(f"127.0.0.1:{policy.ports[1]}", KEYS["FUNCANON_CLIENT_KEY"], KEEPALIVE) as channel:
        assert policy_pb2_grpc.PolicyServiceStub(channel).Info(policy_pb2.InfoRequest(), timeout=10).horizon > 0


def test_the_estop_stops_the_task_and_latches(stack: tuple[str, list[Service], Path]) -> None:
    url, _, _ = stack
    try:
        task = run_task(url, LONG_POUR, during=lambda _: httpx.post(url + "/estop", timeout=10, headers=CLIENT))
        assert task["status"] == "failed" and "e-stop" in task["failure"]
        loop = next(e for e in task["events"] if e["event"] == "loop")
        assert loop["estop_ms"] is not None  # the hold was sent (its latency: bench gateway)
        r = httpx.post(url + "/tasks", json=POUR, timeout=10, headers=CLIENT)
        assert r.status_code == 409 and "e-stop" in r.json()["detail"]
        assert httpx.post(url + "/estop/reset", timeout=10, headers=CLIENT).status_code == 403  # the operator's
    finally:
        assert httpx.post(url + "/estop/reset", timeout=10, headers=OPERATOR).status_code == 200


def test_cancel_ends_the_task(stack: tuple[str, list[Service], Path]) -> None:
    url, _, _ = stack
    task = run_task(url, LONG_POUR, during=lambda task_id: httpx.post(f"{url}/tasks/{task_id}/cancel", timeout=10,
                                                                     headers=CLIENT))
    assert task["status"] == "cancelled"


def _registered_scene(url: str) -> list[dict[str, Any]]:
    """A kettle and a cup on a (virtual) table in front of the arm: the cup's mesh given to the stack's aligner
    beforehand (the request names it by key), the kettle's sent with the request itself (base64), which the
    aligner must not have had."""
    import base64
    import hashlib

    from funcanon.objects.families import make_object

    scene = []
    # where the sim's objects stand seen from its Panda's base (on the table top, 0.40-0.75 m out, 0.3 m aside)
    for name, seed, xy in (("kettle", 8, (0.65, -0.12)), ("cup", 0, (0.6, 0.2))):
        data = make_object(name, seed).mesh.export(file_type="obj").encode()
        key = hashlib.sha256(data).hexdigest()
        pose = {"position": [*xy, 0.0], "quat_xyzw": [0, 0, 0, 1]}
        if name == "kettle":
            r = httpx.post(url + "/align", data={"action": "grasp", "role": "passive", "mesh_key": key}, timeout=30,
                           headers=CLIENT)
            assert r.status_code == 404, r.text  # not there yet: the task's upload is what brings it
            scene.append({"name": name, "category": name, "mesh": base64.b64encode(data).decode(),
                          "mesh_format": "obj", "pose": pose})
            continue
        r = httpx.post(url + "/align", data={"action": "grasp", "role": "passive", "category": name},
                       files={"file": (f"{name}.obj", data)}, timeout=120, headers=CLIENT)
        assert r.status_code == 200, r.text
        scene.append({"name": name, "category": name, "mesh_key": key, "pose": pose})
    return scene


def test_a_task_on_the_franka_driver_drives_the_arm_over_libfranka(stack: tuple[str, list[Service], Path]) -> None:
    """The real-robot path: the plan, the aligner's frames of the user's meshes at their registered poses (one
    mesh uploaded with the task), the policy's chunks, and the arm (franky-sim, over libfranka's protocol) driven
    under the safety layer. franky-sim has no objects, so the gripper closes on nothing and the grasp must be
    found empty; with no arm at the address the task fails at once, saying so."""
    url, services, _ = stack
    aligner = next(s for s in services if s.name == "aligner")
    body = {"instruction": "pour water from the kettle into the cup", "driver": "franka",
            "scene": _registered_scene(f"http://127.0.0.1:{aligner.ports[0]}")}
    r = httpx.post(url + "/tasks", json=body, timeout=10, headers=CLIENT)
    assert r.status_code == 403 and "operator key" in r.json()["detail"]  # a client may not move the real arm
    task = run_task(url, body, headers=OPERATOR)
    assert task["status"] == "failed" and f"could not connect to the Franka at {ARM}" in task["failure"]
    with franky_sim(ARM):
        task = run_task(url, body, headers=OPERATOR)
    assert [(s["action"], s["object"]) for s in task["plan"]] == [("grasp", "kettle"), ("pour", "cup")]
    assert task["status"] == "failed" and task["failure"] in (
        "step 1: the grasp of the kettle did not hold", "step 1 (grasp) ran past its 20 s limit"), task["failure"]
    loop = next(e for e in task["events"] if e["event"] == "loop")
    assert loop["commands"] > 100 and loop["command_rate_hz"] > 50 and not loop["safety"].get("invalid")
    if task["failure"].endswith("did not hold"):  # the step ran to its end: the hand went toward the kettle
        done = next(e for e in task["events"] if e["event"] == "step_done")
        kettle = np.array(body["scene"][0]["pose"]["position"])
        assert done["chunks"] >= 1
        # by 10 cm or more (franky-sim's arm at 0.3 of the Panda's dynamics trails the commands)
        assert np.linalg.norm(np.subtract(done["hand_from"], kettle)) - np.linalg.norm(
            np.subtract(done["hand_to"], kettle)) > 0.1, done
        # and the gripper closed where the step ended, not where the trailing arm was: the gateway waits for the
        # hand to settle on the step's last pose (within 5 mm; 0.5 s here, and 4.7 cm from the handle's pinch point
        # in the run seen, where it closed some 15 cm above the handle before)
        assert np.linalg.norm(np.subtract(done["hand_to"], done["target_to"])) < 0.008 and done["settle_s"] < 3, done


def test_a_policy_worker_killed_mid_task_never_leaves_it_running(stack: tuple[str, list[Service], Path]) -> None:
    url, _, state = stack
    pids = status(state)["services"]["policy-worker"]["pids"]
    task = run_task(url, LONG_POUR, during=lambda _: os.kill(pids[0], signal.SIGKILL))
    assert task["status"] in ("succeeded", "failed")
    assert 0 <= task["policy_seed"] < 2**63  # none was given: one was drawn for the task, and given back
    if task["status"] == "failed":
        assert task["failure"]  # a reason, e.g. the policy's chunk came too late
    events = [e["event"] for e in task["events"]]
    assert "loop" in events  # the control loop was stopped and reported


def _restarted(state: Path, name: str, before: int, timeout_s: float = 90) -> None:
    """Wait until the supervisor has started `name` again and its healthcheck passes."""
    svc = next(s for s in load(port_offset=OFFSET) if s.name == name)
    deadline = time.monotonic() + timeout_s
    while status(state)["services"][name]["restarts"] <= before:
        assert time.monotonic() < deadline, f"{name} was not restarted: {status(state)['services'][name]}"
        time.sleep(0.5)
    assert wait_healthy(svc, state, timeout_s), f"{name} is not healthy again"


# the sim is called every control cycle; the policy front-end only while a chunk stream is open (its death between
# two streams is found at the next one: within a chunk's timeout, 5 s)
@pytest.mark.parametrize("name,named,within_s", [("sim", "the sim service at", 1.0),
                                                 ("policy", "the policy service at", 5.0)])
def test_a_service_killed_mid_pour_fails_the_task_at_once_naming_it_and_comes_back(
        stack: tuple[str, list[Service], Path], name: str, named: str, within_s: float) -> None:
    """kill -9 of the sim (the driver's) or the policy front-end (the chunks') during a pour: the task ends
    `failed` soon (the sim's within a second), its reason names the service; the supervisor starts it again and
    the next task runs its plan on the robot."""
    url, _, state = stack
    before = status(state)["services"][name]["restarts"]
    killed_at: list[float] = []

    def kill(_: str) -> None:
        killed_at.append(time.time())
        os.kill(status(state)["services"][name]["pids"][0], signal.SIGKILL)

    task = run_task(url, LONG_POUR, during=kill)
    ended = next(e for e in reversed(task["events"]) if e["event"] == "status")
    assert task["status"] == "failed" and named in task["failure"], task["failure"]
    assert ended["t"] - killed_at[0] <= within_s, (ended["t"] - killed_at[0], task["failure"])
    _restarted(state, name, before)
    task = run_task(url, {**POUR, "policy_seed": 0})
    assert any(e["event"] == "step_done" for e in task["events"]), task["failure"]  # the robot moved again


@pytest.mark.parametrize("mode", list(schemathesis.GenerationMode), ids=lambda m: m.value)
def test_no_request_to_any_service_gets_a_server_error(stack: tuple[str, list[Service], Path],
                                                       mode: schemathesis.GenerationMode) -> None:
    """Schemathesis over each of the five OpenAPIs of the running stack, with the client key (last: the sessions
    it opens on the sim stay until they idle out)."""
    _, services, _ = stack
    for name in HTTP_SERVICES:
        assert_no_server_errors(_http(services, name), mode, max_examples=8, headers=CLIENT)
    assert httpx.post(_http(services, "gateway") + "/estop/reset", timeout=10, headers=OPERATOR).status_code == 200
