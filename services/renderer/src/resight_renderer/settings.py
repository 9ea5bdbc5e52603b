"""Settings of the renderer service (environment ``RESIGHT_RENDERER_*``)."""

from __future__ import annotations

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class RendererSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="RESIGHT_RENDERER_", extra="ignore")

    max_views: int = Field(64, ge=1, le=1024)  # poses per request
    # pixels per request (views x width x height): one 8192 x 8192 view (what the intrinsics' check lets
    # through) would take gigabytes; 16 Mpx is 52 views of 640 x 480
    max_pixels: int = Field(16_000_000, ge=1)
    max_depth_m: float = Field(20.0, gt=0.1)  # default far plane, metres
    hole_fill_px: int = Field(2, ge=0, le=6)  # hole-fill window half-size, pixels
    sync_min_period_s: float = Field(1.0, ge=0.0)  # at most one map pull per period, seconds
    sync_timeout_s: float = Field(10.0, gt=0.0)  # map pull query timeout, seconds
    workers: int = Field(1, ge=1, le=8)  # concurrent render requests
    # numba threads per render: 1 beside the other services on a 2-core machine (two threads then take
    # about as long as one and more CPU); more on a ground station with idle cores
    threads: int = Field(1, ge=1, le=64)
