"""The decomposer service over a real socket, and schemathesis against its OpenAPI spec."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest
import schemathesis

from services.decomposer.app import create_app
from services.decomposer.settings import DecomposerSettings
from tests.servers import assert_no_server_errors, serve


@pytest.fixture(scope="module")
def url() -> Iterator[str]:
    with serve(create_app(DecomposerSettings())) as base:
        yield base


def post(url: str, body: object) -> httpx.Response:
    return httpx.post(url + "/decompose", json=body, timeout=30)


def test_decompose(url: str) -> None:
    r = post(url, {"instruction": "pour water from the teapot into the cup"})
    assert r.status_code == 200
    assert r.json() == {"task": "pour water from the teapot into the cup", "steps": [
        {"step": 1, "action": "grasp", "actor": "robot gripper", "object": "teapot"},
        {"step": 2, "action": "pour", "actor": "teapot", "object": "cup"}]}


def test_scene_grounding(url: str) -> None:
    r = post(url, {"instruction": "pour water from the kettle into the cup", "scene_objects": ["teapot", "cup"]})
    assert r.status_code == 200 and r.json()["steps"][0]["object"] == "teapot"
    r = post(url, {"instruction": "pick up the banana", "scene_objects": ["teapot", "cup"]})
    assert r.status_code == 422 and "candidates: teapot, cup" in r.json()["detail"]


def test_llm_without_a_server_falls_back_with_a_warning(url: str) -> None:
    r = post(url, {"instruction": "pick up the cup", "backend": "llm"})
    assert r.status_code == 200 and "used the rules backend" in r.json()["warnings"][0]


@pytest.mark.parametrize(
    ("body", "reason"),
    [
        ({"instruction": ""}, "empty"),
        ({"instruction": "   "}, "empty"),
        ({"instruction": "x" * 2001}, "at most 2000 characters"),
        ({"instruction": "hello there"}, "no manipulation verb"),
        ({"instruction": "pick up the cup", "backend": "gpt"}, "backend"),
        ({"instruction": 42}, "instruction"),
        ({}, "instruction: Field required"),
        ([], "body"),
    ],
)
def test_bad_input_is_422_with_a_reason(url: str, body: object, reason: str) -> None:
    r = post(url, body)
    assert r.status_code == 422
    assert reason in r.json()["detail"]


def test_malformed_json_is_422(url: str) -> None:
    r = httpx.post(url + "/decompose", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 422


def test_decompose_metrics(url: str) -> None:
    post(url, {"instruction": "hello there"})
    text = httpx.get(url + "/metrics").text
    assert 'funcanon_decompose_total{backend="rules",outcome="rejected"}' in text
    assert 'funcanon_decompose_total{backend="rules",outcome="ok"}' in text


@pytest.mark.parametrize("mode", list(schemathesis.GenerationMode), ids=lambda m: m.value)
def test_no_input_gives_a_server_error(url: str, mode: schemathesis.GenerationMode) -> None:
    assert_no_server_errors(url, mode, max_examples=100)
