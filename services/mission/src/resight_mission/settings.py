"""Mission service settings (environment ``RESIGHT_MISSION_*``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict
from resight import vehicles
from resight.settings import BusSettings


class MissionSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="RESIGHT_MISSION_", extra="ignore")

    drone_id: str = "0"
    rover_id: str = "0"
    # Exploration: "poster" (up and over the cabinet, Fig. 14), "short" (out, up, scene, back), "none".
    profile: Literal["poster", "short", "none"] = "short"
    # III.C: the rover drives on this far (m, forward) while the drone is away; 0 = it waits
    rover_drive_m: float = Field(0.0, ge=-2.0, le=2.0)
    rate_hz: float = Field(10.0, gt=0, le=100)
    status_rate_hz: float = Field(1.0, gt=0, le=50)
    # The rover's geometry (base frame: x forward, y left, z up), metres. Defaults: the simulated rover.
    deck_in_base_m: tuple[float, float, float] = vehicles.DECK_CENTER_IN_BASE_M
    seat_in_base_m: tuple[float, float, float] = vehicles.SEAT_IN_BASE_M
    drone_camera_in_body_m: tuple[float, float, float] = vehicles.DRONE_CAMERA_IN_BODY_M
    # Fresh-enough inputs
    state_timeout_s: float = Field(2.0, gt=0)
    pose_timeout_s: float = Field(1.0, gt=0)
    command_margin_s: float = Field(10.0, gt=0)
    # a restarted service goes on with the mission in flight from its checkpoint when that was saved
    # within this many seconds (a Tello lands by itself 15 s after its last command)
    resume_within_s: float = Field(10.0, ge=0)
    # the drone's newest frame is asked of drone_link (drone/{id}/video/latest) and waited for this long
    video_timeout_s: float = Field(2.0, gt=0)
    bus: BusSettings = Field(default_factory=BusSettings)
