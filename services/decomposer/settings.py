"""Decomposer settings (FUNCANON_ prefix; the LLM's own settings are FUNCANON_LLM_*)."""

from __future__ import annotations

from services.common.settings import ServiceSettings


class DecomposerSettings(ServiceSettings):
    port: int = 8001
    max_scene_objects: int = 100
