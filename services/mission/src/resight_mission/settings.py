"""Mission service settings (environment ``RESIGHT_MISSION_*``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict
from resight import vehicles
from resight.settings import BusSettings


class MissionSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="RESIGHT_MISSION_", extra="ignore")

    drone_id: str = "0"
    # Several drones on one rover: a mission per drone, one drone on the deck at a time (JSON list,
    # RESIGHT_MISSION_DRONE_IDS='["0","1"]'); empty = drone_id alone
    drone_ids: list[str] = Field(default_factory=list)
    # where each drone waits off the deck, {"1": [x, y, yaw]} (world frame at the rover's start, m and rad,
    # the drone on the floor; PARK flies it there); a drone not named: resight.vehicles.wait_place's default
    wait_places: dict[str, tuple[float, float, float]] = Field(default_factory=dict)
    # the drone on the deck when the service first starts (a checkpoint knows better); None = the first drone
    on_deck: str | None = None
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

    @model_validator(mode="after")
    def _drones(self) -> MissionSettings:
        ids = self.fleet()
        if len(set(ids)) != len(ids) or not all(ids):
            raise ValueError(f"drone_ids must be distinct and non-empty, got {ids}")
        if self.on_deck is not None and self.on_deck not in ("", *ids):
            raise ValueError(f"on_deck {self.on_deck!r} is none of the drones {ids}")
        unknown = sorted(set(self.wait_places) - set(ids))
        if unknown:
            raise ValueError(f"wait_places names drones this service does not fly: {unknown} (drones {ids})")
        return self

    def fleet(self) -> list[str]:
        """The drones this service flies, in order."""
        return list(self.drone_ids) or [self.drone_id]

    def wait_place(self, drone_id: str) -> tuple[float, float, float] | None:
        """Where ``drone_id`` waits off the deck (x, y, yaw; world), None when it has no waiting place."""
        return self.wait_places.get(drone_id) or vehicles.wait_place(drone_id)

    def first_on_deck(self) -> str:
        """The drone on the deck when no checkpoint says otherwise ("" = none)."""
        return self.fleet()[0] if self.on_deck is None else self.on_deck
