"""HTTP mirror of the policy service: POST /policy/predict and GET /policy/info, on the same dispatcher and
checkpoint as the gRPC front-end."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, HTTPException
from google.protobuf.json_format import MessageToDict
from prometheus_client import Gauge
from pydantic import BaseModel, Field

from services.common.app import ReadinessCheck, create_service_app
from services.gen.funcanon.v1 import policy_pb2
from services.policy.convert import PolicyError, as_json
from services.policy.dispatch import Dispatcher
from services.policy.settings import PolicySettings

UINT64_MAX = 2**64 - 1  # the largest step_index and seed policy.proto carries


class PredictBody(BaseModel):
    """One observation, as PolicyObservation in policy.proto."""

    relative_pose: list[list[float]] = Field(description="obs_horizon rows of position (m) + rot6d, oldest first")
    verb: str = Field(max_length=40)
    object_mesh_key: str = Field(max_length=64, description="the SHA-256 the aligner stored the mesh under")
    actor_mesh_key: str = Field("", max_length=64, description="empty: the robot's gripper")
    object_category: str | None = Field(None, max_length=40)
    actor_category: str | None = Field(None, max_length=40)
    timestamp: float = 0.0
    step_index: int = Field(0, ge=0, le=UINT64_MAX)
    seed: int = Field(0, ge=0, le=UINT64_MAX)
    timeout_ms: float = Field(2000.0, gt=0, le=60_000, description="the request's deadline")


def create_app(settings: PolicySettings, dispatcher: Dispatcher, info: policy_pb2.PolicyInfo,
               readiness: dict[str, ReadinessCheck] | None = None) -> FastAPI:
    app = create_service_app("policy", settings, readiness=readiness)
    registry = app.state.metrics.registry
    Gauge("funcanon_policy_duplicate_replies", "worker replies dropped as duplicates (after a redelivery)",
          registry=registry).set_function(lambda: float(getattr(dispatcher, "duplicates", 0)))
    Gauge("funcanon_policy_pending_calls", "calls waiting for a chunk", registry=registry).set_function(
        lambda: float(len(getattr(dispatcher, "pending", ()))))

    @app.get("/policy/info")
    async def policy_info() -> dict[str, Any]:
        """The served checkpoint's configuration, as PolicyInfo in policy.proto."""
        return MessageToDict(info, preserving_proto_field_name=True, always_print_fields_with_no_presence=True)

    @app.post("/policy/predict", responses={200: {}, 404: {}, 422: {}, 503: {}, 504: {}})
    async def predict(body: PredictBody) -> dict[str, Any]:
        """The next action chunk for one observation."""
        obs = policy_pb2.PolicyObservation(
            relative_pose=[v for row in body.relative_pose for v in row], verb=body.verb,
            object_mesh_key=body.object_mesh_key, actor_mesh_key=body.actor_mesh_key,
            object_category=body.object_category or "", actor_category=body.actor_category or "",
            timestamp=body.timestamp, step_index=body.step_index, seed=body.seed)
        try:
            return as_json(await dispatcher.predict(obs, body.timeout_ms / 1000))
        except PolicyError as e:
            raise HTTPException(e.http_status, e.message) from None

    return app
