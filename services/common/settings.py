"""Service settings from environment variables, one prefix for every service: FUNCANON_."""

from __future__ import annotations

from pydantic import SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict


class ServiceSettings(BaseSettings):
    """What every service reads: where to listen, the API key, logging, Redis."""

    model_config = SettingsConfigDict(env_prefix="FUNCANON_", extra="ignore")

    host: str = "127.0.0.1"
    port: int = 8000
    api_key: SecretStr | None = None  # FUNCANON_API_KEY: when set, every route but the probes needs it
    log_level: str = "INFO"
    redis_url: str = "redis://127.0.0.1:6379/0"
