"""Gateway settings (FUNCANON_ prefix): where the other services are, the control rate and the safety limits."""

from __future__ import annotations

from services.common.settings import ServiceSettings


class GatewaySettings(ServiceSettings):
    port: int = 8005
    decomposer_url: str = "http://127.0.0.1:8001"
    aligner_url: str = "http://127.0.0.1:8002"
    policy_target: str = "127.0.0.1:50051"  # gRPC
    sim_target: str = "127.0.0.1:50052"  # gRPC
    rate_hz: float = 100.0  # commands to the driver per second
    watchdog_ms: float = 200.0  # no fresh command for this long: hold the pose and end the stream
    chunk_timeout_s: float = 5.0  # a policy chunk later than this fails the step
    step_limit_s: float = 20.0  # wall-clock limit of one plan step
    lead_s: float = 0.4  # ask for the next chunk when this much of the current one is left
    max_tasks: int = 1  # tasks running at once (one robot)
    workspace_min: tuple[float, float, float] = (-0.30, -0.55, 0.0)
    workspace_max: tuple[float, float, float] = (0.45, 0.55, 0.75)
    max_velocity: float = 1.7  # m/s (libfranka's Panda limits)
    max_acceleration: float = 13.0
    max_rotational_velocity: float = 2.5
    max_rotational_acceleration: float = 25.0
