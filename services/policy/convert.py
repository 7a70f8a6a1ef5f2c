"""Between the wire (policy.proto) and the library (funcanon.policy.inference): requests, chunks, errors."""

from __future__ import annotations

from typing import ClassVar

import grpc
import numpy as np

from funcanon.policy.chunking import ActionChunk
from funcanon.policy.config import POSE_DIM, PolicyConfig
from funcanon.policy.inference import Answer, ChunkRequest, RequestError
from services.gen.funcanon.v1 import policy_pb2


class PolicyError(Exception):
    """A call that ends with a gRPC status (and the HTTP status that mirrors it)."""

    HTTP: ClassVar[dict[grpc.StatusCode, int]] = {
            grpc.StatusCode.INVALID_ARGUMENT: 422, grpc.StatusCode.NOT_FOUND: 404,
            grpc.StatusCode.DEADLINE_EXCEEDED: 504, grpc.StatusCode.UNAVAILABLE: 503,
            grpc.StatusCode.RESOURCE_EXHAUSTED: 429, grpc.StatusCode.INTERNAL: 500}

    def __init__(self, code: grpc.StatusCode, message: str) -> None:
        super().__init__(message)
        self.code, self.message = code, message

    @property
    def http_status(self) -> int:
        return self.HTTP.get(self.code, 500)


def to_request(obs: policy_pb2.PolicyObservation, obs_horizon: int) -> ChunkRequest:
    """A library request; RequestError when the pose values cannot be shaped."""
    poses = np.asarray(obs.relative_pose, dtype=np.float32)
    if poses.size != obs_horizon * POSE_DIM:
        raise RequestError(f"relative_pose needs {obs_horizon} x {POSE_DIM} values (position + rot6d per "
                           f"observation), got {poses.size}")
    return ChunkRequest(poses.reshape(obs_horizon, POSE_DIM), obs.verb, obs.object_mesh_key, obs.actor_mesh_key,
                        obs.object_category or None, obs.actor_category or None, int(obs.seed))


def to_proto(answer: Answer, obs: policy_pb2.PolicyObservation) -> policy_pb2.ActionChunk:
    """The wire's chunk: poses flattened row by row, with the observation it answers and the batch it came from."""
    chunk = answer.chunk
    return policy_pb2.ActionChunk(observation_timestamp=obs.timestamp, step_index=obs.step_index,
                                  horizon=len(chunk), poses=chunk.poses.ravel().tolist(),
                                  gripper=chunk.gripper.tolist(), progress=chunk.progress.tolist(),
                                  batch_size=answer.batch_size, compute_ms=answer.compute_ms)


def from_proto(message: policy_pb2.ActionChunk) -> ActionChunk:
    """The library's chunk from the wire's (to_proto's inverse); ValueError where the channels disagree in length."""
    poses = np.asarray(message.poses, dtype=float)
    horizon = len(message.progress)
    if poses.size != horizon * POSE_DIM or len(message.gripper) != horizon:
        raise ValueError(f"a chunk of {horizon} poses needs {horizon * POSE_DIM} pose values and {horizon} gripper "
                         f"values, got {poses.size} and {len(message.gripper)}")
    return ActionChunk(poses.reshape(horizon, POSE_DIM), np.asarray(message.gripper, dtype=float),
                       np.asarray(message.progress, dtype=float))


def to_info(config: PolicyConfig, checkpoint_sha256: str) -> policy_pb2.PolicyInfo:
    """What a client needs of the served checkpoint's configuration."""
    return policy_pb2.PolicyInfo(obs_horizon=config.obs_horizon, horizon=config.horizon,
                                 n_action_steps=config.n_action_steps, symmetric_yaw=config.symmetric_yaw,
                                 checkpoint_sha256=checkpoint_sha256)


def status_of(error: Exception) -> PolicyError:
    """The status a library error ends a call with: bad values INVALID_ARGUMENT, an unknown mesh NOT_FOUND, and
    anything the model raised INTERNAL."""
    if isinstance(error, PolicyError):
        return error
    if isinstance(error, RequestError):
        code = grpc.StatusCode.NOT_FOUND if error.code == "not_found" else grpc.StatusCode.INVALID_ARGUMENT
        return PolicyError(code, str(error))
    return PolicyError(grpc.StatusCode.INTERNAL, f"the policy failed on this request: {type(error).__name__}: "
                                                 f"{str(error)[:200]}")


def as_json(chunk: policy_pb2.ActionChunk) -> dict[str, object]:
    """The HTTP mirror's body: poses as rows."""
    poses = np.asarray(chunk.poses, dtype=float).reshape(-1, POSE_DIM)
    return {"observation_timestamp": chunk.observation_timestamp, "step_index": chunk.step_index,
            "horizon": chunk.horizon, "poses": np.round(poses, 6).tolist(),
            "gripper": [round(float(g), 6) for g in chunk.gripper],
            "progress": [round(float(p), 6) for p in chunk.progress],
            "batch_size": chunk.batch_size, "compute_ms": round(chunk.compute_ms, 3)}
