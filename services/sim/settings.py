"""Sim service settings (FUNCANON_ prefix)."""

from __future__ import annotations

from services.common.settings import ServiceSettings


class SimSettings(ServiceSettings):
    port: int = 8004  # HTTP mirror
    grpc_port: int = 50052
    max_sessions: int = 8
    idle_timeout_s: float = 300.0  # a session nobody called for this long is reclaimed
    grpc_workers: int = 8
    # SCHED_FIFO priority of every thread (needs CAP_SYS_NICE), below the gateway's control loop; 0: normal. The
    # loop waits on each physics tick, so a tick delayed by other processes is a late command (bench gateway)
    priority: int = 0
