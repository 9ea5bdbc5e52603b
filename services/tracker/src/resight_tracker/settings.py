"""Settings of ``python -m resight_tracker`` (environment ``RESIGHT_TRACKER_*``)."""

from __future__ import annotations

from pydantic import field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict
from resight.bus import keys


class TrackerSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="RESIGHT_TRACKER_", extra="ignore")

    drone_ids: list[str] = ["0"]
    rover_id: str = "0"
    # The seated drone's camera in the rover camera's frame (OpenCV axes): 0 cm lateral, 4 cm up,
    # 11 cm behind (paper IV.A), m.
    seat_in_rover_camera_m: tuple[float, float, float] = (0.0, -0.04, -0.11)
    # The drone camera in the drone body frame (x forward, y left, z up), m.
    camera_in_body_m: tuple[float, float, float] = (0.0505, 0.0, 0.0)
    takeoff_height_m: float = 0.8

    @field_validator("drone_ids", mode="before")
    @classmethod
    def _split(cls, v: object) -> object:
        return [p.strip() for p in v.split(",") if p.strip()] if isinstance(v, str) else v

    @field_validator("drone_ids")
    @classmethod
    def _ids(cls, v: list[str]) -> list[str]:
        for d in v:
            keys.drone_pose(d)
        return v

    @field_validator("rover_id")
    @classmethod
    def _rover(cls, v: str) -> str:
        keys.rover_rgbd(v)
        return v
