"""Service settings from environment variables, one prefix for every service: FUNCANON_."""

from __future__ import annotations

from typing import Literal

from pydantic import SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict


class ServiceSettings(BaseSettings):
    """What every service reads: where to listen, its keys, logging, Redis."""

    model_config = SettingsConfigDict(env_prefix="FUNCANON_", extra="ignore")

    host: str = "127.0.0.1"
    port: int = 8000
    client_key: SecretStr | None = None  # FUNCANON_CLIENT_KEY: decompose, align, transfer, predict, sim tasks
    operator_key: SecretStr | None = None  # FUNCANON_OPERATOR_KEY: a client's calls, a real robot, e-stop reset
    auth: Literal["on", "off"] = "on"  # off: no key asked of anyone (a developer's machine); on with no key: only
    # the probes answer
    read_timeout_s: float = 30.0  # a request body's next part must come within this (else 408)
    log_level: str = "INFO"
    redis_url: str = "redis://127.0.0.1:6379/0"
