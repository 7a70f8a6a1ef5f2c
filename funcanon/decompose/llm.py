"""The `llm` backend: an OpenAI-compatible chat-completions client (vLLM, Ollama, a hosted API).

A reply is validated against the plan schema and the gripper rules; an invalid one gets one repair request.
Failures raise `LLMUnavailable` (funcanon.chat.ChatUnavailable) or `LLMInvalidReply`; `decompose()` turns
both into a rules fallback.
"""

from __future__ import annotations

import json
import re

from pydantic import ValidationError
from pydantic_settings import SettingsConfigDict

from funcanon.chat import ChatClient, ChatSettings
from funcanon.decompose import prompt
from funcanon.decompose.lexicon import normalize_task
from funcanon.decompose.validate import plan_problems
from funcanon.schemas import AVOStep, Plan


class LLMSettings(ChatSettings):
    """`FUNCANON_LLM_BASE_URL`, `FUNCANON_LLM_MODEL`, `FUNCANON_LLM_API_KEY` and the bounds on waiting."""

    model_config = SettingsConfigDict(env_prefix="FUNCANON_LLM_")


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


class LLMClient(ChatClient):
    """The decomposition conversation: the paper's prompt, validation, one repair request."""

    def __init__(self, settings: LLMSettings | None = None) -> None:
        super().__init__(settings or LLMSettings(), "FUNCANON_LLM_BASE_URL")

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
