"""An OpenAI-compatible chat-completions client (vLLM, Ollama, a hosted API) with bounded waiting.

Shared by the decomposer's LLM backend (FUNCANON_LLM_*) and functional recognition's VLM (FUNCANON_VLM_*).
"""

from __future__ import annotations

import time
from typing import Any

import httpx
from pydantic_settings import BaseSettings


class ChatSettings(BaseSettings):
    """Where the server is and how long to wait; subclasses set the environment prefix."""

    base_url: str | None = None  # e.g. http://127.0.0.1:8000/v1
    model: str = "gpt-4o"
    api_key: str | None = None
    timeout_s: float = 20.0
    max_retries: int = 2  # on connection errors, 429 and 5xx
    backoff_s: float = 0.25


class ChatUnavailable(RuntimeError):
    """The server is not configured, could not be reached, or kept failing within the retry budget."""


class ChatClient:
    """POST {base_url}/chat/completions; retries connection errors, 429 and 5xx with exponential back-off."""

    def __init__(self, settings: ChatSettings, env_name: str = "FUNCANON_LLM_BASE_URL") -> None:
        if not settings.base_url:
            raise ChatUnavailable(f"{env_name} is not set")
        self.settings = settings
        headers = {"Authorization": f"Bearer {settings.api_key}"} if settings.api_key else {}
        self._http = httpx.Client(base_url=settings.base_url.rstrip("/"), headers=headers, timeout=settings.timeout_s)

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> ChatClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def chat(self, messages: list[dict[str, Any]], max_tokens: int | None = None) -> str:
        """The first choice's text."""
        body: dict[str, Any] = {"model": self.settings.model, "messages": messages, "temperature": 0}
        if max_tokens:
            body["max_tokens"] = max_tokens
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
                raise ChatUnavailable(f"HTTP {r.status_code}: {r.text[:200]}")
            try:
                return str(r.json()["choices"][0]["message"]["content"])
            except (ValueError, KeyError, IndexError, TypeError):
                raise ChatUnavailable("the server's reply is not a chat completion") from None
        raise ChatUnavailable(f"no answer after {self.settings.max_retries + 1} tries ({last})")
