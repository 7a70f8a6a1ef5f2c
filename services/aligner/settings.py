"""Aligner settings (FUNCANON_ prefix)."""

from __future__ import annotations

from services.common.settings import ServiceSettings


class AlignerSettings(ServiceSettings):
    port: int = 8002
    max_upload_mb: float = 50.0
    max_faces: int = 500_000
    cache_ttl_s: int = 7 * 24 * 3600
