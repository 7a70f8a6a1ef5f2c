"""Sim service settings (FUNCANON_ prefix)."""

from __future__ import annotations

from services.common.settings import ServiceSettings


class SimSettings(ServiceSettings):
    port: int = 8004  # HTTP mirror
    grpc_port: int = 50052
    max_sessions: int = 8
    idle_timeout_s: float = 300.0  # a session nobody called for this long is reclaimed
    grpc_workers: int = 8
