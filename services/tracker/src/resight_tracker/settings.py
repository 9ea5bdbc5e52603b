"""Settings of ``python -m resight_tracker`` (environment ``RESIGHT_TRACKER_*``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict
from resight import vehicles
from resight.bus import keys
from resight.settings import split_list


class TrackerSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="RESIGHT_TRACKER_", extra="ignore")

    drone_ids: list[str] = ["0"]
    rover_id: str = "0"
    # The drone camera in the drone body frame (x forward, y left, z up), m.
    camera_in_body_m: tuple[float, float, float] = vehicles.DRONE_CAMERA_IN_BODY_M
    takeoff_height_m: float = vehicles.DRONE_TAKEOFF_HEIGHT_M
    # Where the map is rendered for the VO's anchors and the hand-over: "service" asks the renderer
    # service (falling back to a local render of the tracker's copy of the map when it misses
    # ``render_deadline_s``); "local" always renders the copy here.
    render: Literal["service", "local"] = "service"
    render_deadline_s: float = Field(0.5, gt=0.0, le=10.0)
    # after a missed deadline, render locally this long before asking the service again, s
    render_retry_s: float = Field(5.0, ge=0.0)
    map_sync_period_s: float = Field(2.0, ge=0.0)  # at most one pull of the map copy per period, s
    # drone frames waiting to be decoded (every H.264 unit must be: a refused one costs the frames up
    # to the next key frame); 60 = 2 s of the Tello's 30 fps
    video_queue: int = Field(60, ge=2, le=1000)
    # every track's checkpoint is written this often (RESIGHT_RUN_DIR/tracker-{id}.json); a restarted
    # tracker takes over a track checkpointed within resume_within_s while its drone flies
    checkpoint_hz: float = Field(5.0, gt=0.0, le=50.0)
    resume_within_s: float = Field(10.0, ge=0.0)

    @field_validator("drone_ids", mode="before")
    @classmethod
    def _split(cls, v: object) -> object:
        return split_list(v) if isinstance(v, str) else v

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
