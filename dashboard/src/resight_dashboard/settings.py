"""Dashboard settings (environment ``RESIGHT_DASHBOARD_*``). Built in ``main()``, never at import."""

from __future__ import annotations

import secrets

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict
from resight.bus import keys
from resight.settings import EnvSettings, split_list


class UnsafeSettings(ValueError):
    """Settings that must not be used outside development."""


class DashboardSettings(BaseSettings):
    """The operator dashboard. Units in the names; defaults are for one rover and one drone."""

    model_config = SettingsConfigDict(env_prefix="RESIGHT_DASHBOARD_", extra="ignore")

    host: str = "127.0.0.1"
    # 0 = any free port (the real one is logged).
    port: int = Field(default=8080, ge=0, le=65535)
    # Bearer token every control needs. Required outside development (RESIGHT_ENV=prod).
    token: SecretStr | None = None
    # Vehicle ids known from the start (comma separated); ids seen on the bus are added.
    drones: list[str] = Field(default_factory=lambda: ["0"])
    rovers: list[str] = Field(default_factory=lambda: ["0"])
    # At most this many vehicles of each kind are tracked (a misbehaving publisher cannot grow memory).
    max_vehicles: int = Field(default=16, ge=1, le=256)
    # Images to the browser: longest side after downscaling, JPEG quality, rate cap per stream.
    image_max_side_px: int = Field(default=640, ge=32, le=4096)
    jpeg_quality: int = Field(default=75, ge=10, le=100)
    image_max_hz: float = Field(default=10.0, gt=0.0, le=60.0)
    # The camera streams are subscribed only while a browser is connected, and for this long after an
    # HTTP client last asked for one of their images, seconds.
    image_lease_s: float = Field(default=10.0, gt=0.0, le=3600.0)
    # Depth colourisation range, metres (beyond it saturates; 0 = no measurement, drawn black).
    depth_max_m: float = Field(default=6.0, gt=0.0, le=100.0)
    # Renderer's view from the drone's tracked pose (paper Fig. 11/14): rate and image width.
    render_hz: float = Field(default=2.0, ge=0.0, le=30.0)
    render_width_px: int = Field(default=480, ge=32, le=4096)
    # Top-down map refresh period, seconds, and the number of map points fetched.
    map_period_s: float = Field(default=2.0, gt=0.0, le=600.0)
    map_max_points: int = Field(default=40000, ge=0, le=2_000_000)
    map_cell_m: float = Field(default=0.03, gt=0.0, le=1.0)
    # Trajectory history per vehicle (points) and the spacing between kept points, metres.
    trajectory_points: int = Field(default=3000, ge=10, le=100_000)
    trajectory_spacing_m: float = Field(default=0.02, ge=0.0, le=10.0)
    # Timeouts of control queries, seconds (a drone's land is acknowledged when it has landed).
    command_timeout_s: float = Field(default=5.0, gt=0.0, le=120.0)
    drone_command_timeout_s: float = Field(default=20.0, gt=0.0, le=300.0)
    query_timeout_s: float = Field(default=2.0, gt=0.0, le=60.0)
    # Rover drive limits accepted by the API (the rover driver enforces its own too).
    max_linear_mps: float = Field(default=0.5, gt=0.0, le=5.0)
    max_angular_radps: float = Field(default=1.5, gt=0.0, le=10.0)
    # Allow starting recordings (runs `resight record` as a child process).
    recorder: bool = True
    # WebSocket keep-alive: a client that does not answer pings within this is dropped, seconds.
    ws_ping_s: float = Field(default=10.0, gt=0.0, le=600.0)

    @field_validator("drones", "rovers", mode="before")
    @classmethod
    def _parse_ids(cls, value: object) -> object:
        return split_list(value)

    @field_validator("drones", "rovers")
    @classmethod
    def _check_ids(cls, value: list[str], info: object) -> list[str]:
        name = str(getattr(info, "field_name", "ids")).upper()
        for v in value:
            if not keys.is_id(v):
                raise ValueError(f"RESIGHT_DASHBOARD_{name}: invalid id {v!r} (letters, digits, '_', '-', '.')")
        return value

    @field_validator("token")
    @classmethod
    def _check_token(cls, value: SecretStr | None) -> SecretStr | None:
        if value is not None and len(value.get_secret_value()) < 8:
            raise ValueError("RESIGHT_DASHBOARD_TOKEN: too short (use at least 8 characters)")
        return value


def resolve_token(settings: DashboardSettings, env: EnvSettings) -> tuple[str, bool]:
    """The bearer token to require, and whether it was generated (development only).

    Outside development a missing token is refused: the server must not start with open controls.
    """
    if settings.token is not None:
        return settings.token.get_secret_value(), False
    if env.env != "dev":
        raise UnsafeSettings(
            f"RESIGHT_DASHBOARD_TOKEN is not set and RESIGHT_ENV={env.env}: refusing to start a dashboard "
            "whose controls anyone could use (set a token of at least 8 characters)"
        )
    return secrets.token_urlsafe(18), True
