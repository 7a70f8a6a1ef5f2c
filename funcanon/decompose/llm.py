"""The `llm` backend: an OpenAI-compatible chat-completions client (vLLM, Ollama, a hosted API).

A reply is validated against the plan schema and the gripper rules; an invalid one gets one repair request.
Failures raise `LLMUnavailable` or `LLMInvalidReply`; `decompose()` turns both into a rules fallback.
"""

from __future__ import annotations

import json
import re
import time
from typing import Any

import httpx
from pydantic import ValidationError
from pydantic_settings import BaseSettings, SettingsConfigDict

from funcanon.decompose import prompt
from funcanon.decompose.lexicon import normalize_task
from funcanon.decompose.validate import plan_problems
from funcanon.schemas import AVOStep, Plan


class LLMSettings(BaseSettings):
    """`FUNCANON_LLM_BASE_URL`, `FUNCANON_LLM_MODEL`, `FUNCANON_LLM_API_KEY` and the bounds on waiting."""

    model_config = SettingsConfigDict(env_prefix="FUNCANON_LLM_")

    base_url: str | None = None  # e.g. http://127.0.0.1:8000/v1
    model: str = "gpt-4o"
    api_key: str | None = None
    timeout_s: float = 20.0
    max_retries: int = 2  # on connection errors, 429 and 5xx
    backoff_s: float = 0.25


class LLMUnavailable(RuntimeError):
    """The server could not be reached or kept failing within the retry budget."""


class LLMInvalidReply(RuntimeError):
    """The model's reply was not a valid plan, even after one repair request."""


_FENCE = re.compile(r"```(?:json)?\s*(.*?)```", re.S)


def parse_reply(content: str, instruction: str) -> tuple[Plan | None, list[str]]:
    """A plan from a reply's text (JSON, possibly fenced), or None and the problems found."""
    m = _FENCE.search(content)
    text = m.group(1) if m else content
    start, end = text.find("{"), text.rfind("}")
    if start < 0 or end <= start:
        return None, ["the reply contains no JSON object"]
    try:
        data = json.loads(text[start : end + 1])
    except json.JSONDecodeError as e:
        return None, [f"the reply is not valid JSON ({e.msg})"]
    if not isinstance(data, dict) or not isinstance(data.get("steps"), list):
        return None, ["the reply must be an object with a 'steps' list"]
    try:
        steps = [AVOStep.model_validate(s) for s in data["steps"]]
    except ValidationError as e:
        err = e.errors()[0]
        return None, [f"a step is invalid: {'.'.join(map(str, err['loc']))}: {err['msg']}"]
    steps = [s.model_copy(update={"actor": s.actor.lower().strip(), "object": s.object.lower().strip()}) for s in steps]
    problems = plan_problems(steps)
    if problems:
        return None, problems
    return Plan(task=normalize_task(instruction), steps=steps), []


class LLMClient:
    """Chat-completions client with bounded timeouts and retries."""

    def __init__(self, settings: LLMSettings | None = None, transport: httpx.BaseTransport | None = None) -> None:
        self.settings = settings or LLMSettings()
        if not self.settings.base_url:
            raise LLMUnavailable("FUNCANON_LLM_BASE_URL is not set")
        headers = {"Authorization": f"Bearer {self.settings.api_key}"} if self.settings.api_key else {}
        self._http = httpx.Client(
            base_url=self.settings.base_url.rstrip("/"), headers=headers,
            timeout=self.settings.timeout_s, transport=transport,
        )

    def close(self) -> None:
        self._http.close()

    def chat(self, messages: list[dict[str, str]]) -> str:
        """One completion's text; retries connection errors, 429 and 5xx, then raises LLMUnavailable."""
        body: dict[str, Any] = {"model": self.settings.model, "messages": messages, "temperature": 0}
        last = "no attempt"
        for attempt in range(self.settings.max_retries + 1):
            if attempt:
                time.sleep(self.settings.backoff_s * 2 ** (attempt - 1))
            try:
                r = self._http.post("/chat/completions", json=body)
            except httpx.HTTPError as e:
                last = f"{type(e).__name__}: {e}"
                continue
            if r.status_code == 429 or r.status_code >= 500:
                last = f"HTTP {r.status_code}"
                continue
            if r.status_code >= 400:
                raise LLMUnavailable(f"HTTP {r.status_code}: {r.text[:200]}")
            try:
                return str(r.json()["choices"][0]["message"]["content"])
            except (ValueError, KeyError, IndexError, TypeError):
                raise LLMUnavailable("the server's reply is not a chat completion") from None
        raise LLMUnavailable(f"no answer after {self.settings.max_retries + 1} tries ({last})")

    def decompose(self, instruction: str) -> Plan:
        """Ask for a plan; one repair request if the first reply is invalid."""
        messages = [
            {"role": "system", "content": prompt.system_prompt()},
            {"role": "user", "content": prompt.user_prompt(instruction)},
        ]
        content = self.chat(messages)
        plan, problems = parse_reply(content, instruction)
        if plan is not None:
            return plan
        messages += [
            {"role": "assistant", "content": content},
            {"role": "user", "content": prompt.repair_prompt(problems)},
        ]
        plan, problems = parse_reply(self.chat(messages), instruction)
        if plan is None:
            raise LLMInvalidReply("; ".join(problems))
        return plan
