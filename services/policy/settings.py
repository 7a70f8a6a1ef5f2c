"""Policy service settings (FUNCANON_ prefix): the front-end's and the workers'."""

from __future__ import annotations

from pathlib import Path

from funcanon.policy.config import DEFAULT_CKPT
from services.common.settings import ServiceSettings


class PolicySettings(ServiceSettings):
    port: int = 8003  # HTTP mirror
    grpc_port: int = 50051
    queue: str = "redis"  # redis: batch on a Redis Stream with worker processes; local: in this process
    ckpt: Path = DEFAULT_CKPT
    frames: str = "functional"  # the frames the checkpoint was trained in
    max_batch: int = 64
    max_wait_ms: float = 2.0
    claim_idle_ms: int = 5000  # a worker's entry unanswered this long is taken over by another worker
    max_deliveries: int = 3  # then the entry goes to the dead-letter stream and its caller gets an error
    stream_queue: int = 2  # chunks a StreamActions call holds for a slow client before dropping the oldest
    stream_request_timeout_s: float = 5.0  # per observation of a stream, within the call's deadline
    freeze: bool = True  # trace and freeze the UNet (TorchScript) at start where no compiled package serves a batch
    compiled: bool = True  # sample through the checkpoint's compiled package where `funcanon compile` made one
    torch_threads: int = 1  # per worker process: run one worker per core
    cache_ttl_s: int = 7 * 24 * 3600
    redis_backoff_max_s: float = 2.0
    no_worker_s: float = 2.0  # a request fails (UNAVAILABLE) once no worker has been alive for this long
    heartbeat_file: Path | None = None  # a worker touches it every loop (at least once a second): its healthcheck
