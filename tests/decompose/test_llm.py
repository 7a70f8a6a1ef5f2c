"""The LLM backend: the real httpx client against a chat-completions server on loopback."""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Any

import pytest

from funcanon.decompose import decompose
from funcanon.decompose.llm import LLMSettings
from tests.chat_server import ChatServer

GOOD = {"task": "x", "steps": [{"step": 1, "action": "grasp", "actor": "robot gripper", "object": "teapot"},
                               {"step": 2, "action": "pour", "actor": "teapot", "object": "cup"}]}
BAD = {"task": "x", "steps": [{"step": 1, "action": "pour", "actor": "teapot", "object": "cup"}]}


@pytest.fixture
def chat() -> Iterator[Any]:
    servers: list[ChatServer] = []

    def make(script: list[tuple[int, str]], delay_s: float = 0.0) -> ChatServer:
        servers.append(ChatServer(script, delay_s))
        return servers[-1]

    yield make
    for s in servers:
        s.close()


TEXT = "pour water from the kettle into the cup"


def test_valid_reply_is_the_plan(chat: Any) -> None:
    srv = chat([(200, "```json\n" + json.dumps(GOOD) + "\n```")])
    plan = decompose(TEXT, backend="llm", llm_settings=srv.settings(LLMSettings))
    assert [(s.action, s.actor, s.object) for s in plan.steps] == [("grasp", "robot gripper", "teapot"),
                                                                   ("pour", "teapot", "cup")]
    assert plan.task == TEXT and plan.warnings == []
    req = srv.requests[0]
    assert req["path"] == "/v1/chat/completions" and req["auth"] == "Bearer sk-test"
    assert req["body"]["model"] == "test-model"
    system = req["body"]["messages"][0]["content"]
    assert "6-DOF robotic arm" in system and '"robot gripper"' in system
    assert req["body"]["messages"][1]["content"] == f"Instruction: {TEXT}"


def test_invalid_reply_gets_one_repair(chat: Any) -> None:
    srv = chat([(200, json.dumps(BAD)), (200, json.dumps(GOOD))])
    plan = decompose(TEXT, backend="llm", llm_settings=srv.settings(LLMSettings))
    assert plan.steps[0].object == "teapot" and plan.warnings == []
    assert len(srv.requests) == 2
    repair = srv.requests[1]["body"]["messages"]
    assert repair[2]["role"] == "assistant" and "grasp it first" in repair[3]["content"]


def test_invalid_twice_falls_back_to_rules_with_a_warning(chat: Any) -> None:
    srv = chat([(200, "I cannot do that")])
    plan = decompose(TEXT, backend="llm", llm_settings=srv.settings(LLMSettings))
    assert len(srv.requests) == 2
    assert [s.object for s in plan.steps] == ["kettle", "cup"]  # the rules backend's answer
    assert "invalid after one repair" in plan.warnings[0]


def test_server_errors_are_retried_within_a_bound(chat: Any) -> None:
    srv = chat([(503, ""), (200, json.dumps(GOOD))])
    plan = decompose(TEXT, backend="llm", llm_settings=srv.settings(LLMSettings, max_retries=2))
    assert plan.warnings == [] and len(srv.requests) == 2
    srv = chat([(500, "")])
    plan = decompose(TEXT, backend="llm", llm_settings=srv.settings(LLMSettings, max_retries=1))
    assert len(srv.requests) == 2 and "unavailable" in plan.warnings[0]


def test_timeout_falls_back(chat: Any) -> None:
    srv = chat([(200, json.dumps(GOOD))], delay_s=1.0)
    plan = decompose(TEXT, backend="llm", llm_settings=srv.settings(LLMSettings, timeout_s=0.2, max_retries=0))
    assert "unavailable" in plan.warnings[0] and plan.steps


def test_unset_base_url_falls_back() -> None:
    plan = decompose(TEXT, backend="llm", llm_settings=LLMSettings(base_url=None))
    assert "FUNCANON_LLM_BASE_URL is not set" in plan.warnings[0]
    assert plan.steps[1].action == "pour"


def test_llm_plan_is_grounded_in_the_scene(chat: Any) -> None:
    reply = {"task": "x", "steps": [{"step": 1, "action": "grasp", "actor": "robot gripper", "object": "teapots"},
                                    {"step": 2, "action": "pour", "actor": "teapots", "object": "cup"}]}
    srv = chat([(200, json.dumps(reply))])
    plan = decompose(TEXT, scene_objects=["teapot", "cup"], backend="llm", llm_settings=srv.settings(LLMSettings))
    assert plan.steps[1].actor == "teapot"
