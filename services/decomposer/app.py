"""Decomposer service: POST /decompose, instruction -> plan. Transport only; the work is funcanon.decompose."""

from __future__ import annotations

from typing import Annotated, Literal

import httpx
from fastapi import FastAPI, HTTPException
from prometheus_client import Counter
from pydantic import BaseModel, Field

from funcanon.decompose import MAX_INSTRUCTION_CHARS, DecomposeError, decompose
from funcanon.decompose.llm import LLMSettings
from funcanon.schemas import Plan
from services.common.app import create_service_app
from services.decomposer.settings import DecomposerSettings

SceneName = Annotated[str, Field(min_length=1, max_length=200)]


class DecomposeRequest(BaseModel):
    instruction: str = Field(max_length=MAX_INSTRUCTION_CHARS, examples=["pour water from the teapot into the cup"])
    scene_objects: list[SceneName] | None = Field(default=None, max_length=100, examples=[["teapot", "cup"]])
    backend: Literal["rules", "llm"] = "rules"


def create_app(settings: DecomposerSettings | None = None, llm: LLMSettings | None = None) -> FastAPI:
    settings = settings or DecomposerSettings()
    llm = llm or LLMSettings()

    def llm_reachable() -> bool:
        if not llm.base_url:
            return True  # not configured: requests for it fall back to rules, with a warning
        try:
            return httpx.get(llm.base_url.rstrip("/") + "/models", timeout=2.0).status_code < 500
        except httpx.HTTPError:
            return False

    app = create_service_app("decomposer", settings, readiness={"llm": llm_reachable})
    outcomes = Counter("funcanon_decompose_total", "decompositions", ["backend", "outcome"],
                       registry=app.state.metrics.registry)

    @app.post(
        "/decompose", response_model=Plan, response_model_exclude_defaults=True,
        responses={422: {"description": "empty, too long, or no manipulation verb; the reason is in `detail`"}},
    )
    def decompose_route(req: DecomposeRequest) -> Plan:
        """Decompose an instruction into actor-verb-object steps (the paper's plan JSON)."""
        try:
            plan = decompose(req.instruction, req.scene_objects, req.backend, llm_settings=llm)
        except DecomposeError as e:
            outcomes.labels(req.backend, "rejected").inc()
            raise HTTPException(status_code=422, detail=str(e)) from None
        outcomes.labels(req.backend, "fallback" if plan.warnings and req.backend == "llm" else "ok").inc()
        return plan

    return app


app = create_app()
