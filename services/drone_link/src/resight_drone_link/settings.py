"""Settings of ``python -m resight_drone_link`` (environment ``RESIGHT_DRONE_LINK_*``)."""

from __future__ import annotations

import ipaddress
import math

from pydantic import BaseModel, Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict
from resight.bus import keys
from resight.v1 import common_pb2

from resight_drone_link import camera
from resight_drone_link.camera import TELLO_DFOV_DEG
from resight_drone_link.port import EMULATOR_HOST, EMULATOR_PORT
from resight_drone_link.safety import Limits


class DroneSpec(BaseModel):
    """One drone: its id (key space ``resight/drone/{id}/…``) and where its SDK port is."""

    id: str = "0"
    host: str = EMULATOR_HOST
    port: int = EMULATOR_PORT
    video_port: int = 11111

    @field_validator("id")
    @classmethod
    def _id(cls, v: str) -> str:
        keys.drone_state(v)  # raises naming a bad id
        return v

    @field_validator("host")
    @classmethod
    def _host(cls, v: str) -> str:
        try:
            ipaddress.IPv4Address(v)
        except ValueError:
            raise ValueError(f"drone host {v!r} must be a numeric IPv4 address") from None
        return v

    @field_validator("port", "video_port")
    @classmethod
    def _port(cls, v: int) -> int:
        if not 0 < v < 65536:
            raise ValueError(f"port {v} outside 1..65535")
        return v


class DroneLinkSettings(BaseSettings):
    """``RESIGHT_DRONE_LINK_DRONES='[{"id":"0","host":"127.0.0.1","port":9889}]'`` etc."""

    model_config = SettingsConfigDict(env_prefix="RESIGHT_DRONE_LINK_", extra="ignore")

    drones: list[DroneSpec] = Field(default_factory=lambda: [DroneSpec()])
    state_rate_hz: float = 10.0
    stale_after_s: float = 0.35  # state older than this is reported stale (within 0.5 s)
    # flying while the motors' run time (the state's whole-second ``time:``) has not moved this long: on
    # the ground (the drone came down by itself)
    motor_stop_s: float = Field(3.0, gt=1.0)
    landed_below_m: float = Field(0.35, gt=0.0)  # ... and reads a height under this (a deck is ~0.25 m)
    link_status_rate_hz: float = 2.0
    connect_state_timeout_s: float = 5.0
    reconnect_period_s: float = 1.0  # while not connected, `command` is sent again this often
    reconnect_after_stale_s: float = 3.0  # landed and no state this long → not connected (reconnect)
    keepalive_period_s: float = 5.0  # the Tello lands by itself after 15 s without a command
    keepalive_command: str = "command"
    mission_silence_s: float = 10.0  # land when neither a command nor MissionStatus came for this long
    mission_watchdog: bool = True
    video: bool = True
    # the stream's picture size (the Tello EDU's 960 × 720): the size each frame says it has, checked by
    # whoever decodes it, and the intrinsics attached to it
    camera_width_px: int = Field(960, ge=16, le=8192)
    camera_height_px: int = Field(720, ge=16, le=8192)
    # the camera model attached to each frame (resight_drone_link.camera): "tello" = a published Tello
    # calibration (shipped), a path = a camera_info YAML (resight calibrate camera), "fov" = the pinhole of
    # CAMERA_DFOV_DEG alone (the DIAGONAL field of view), no distortion
    camera_file: str = "tello"
    camera_dfov_deg: float = TELLO_DFOV_DEG
    # access units received but not yet published; more are dropped oldest first (a gap: consumers
    # wait for the next key frame)
    video_queue: int = Field(90, ge=2, le=10_000)
    # the "latest frame" answer: decoded on request from the units since the last key frame, as JPEG
    jpeg_quality: int = Field(90, ge=10, le=100)
    max_group_units: int = Field(300, ge=1, le=10_000)  # units kept for it (a key frame every 30 on a Tello)
    # limits (see safety.Limits)
    max_move_m: float = 3.0
    max_speed_mps: float = 1.0
    max_hover_s: float = 60.0
    min_takeoff_battery_pct: float = 20.0
    geofence: bool = True
    fence_min_m: tuple[float, float, float] = (-1.0, -3.0, 0.2)
    fence_max_m: tuple[float, float, float] = (6.0, 3.0, 2.4)
    pose_max_age_s: float = 1.0
    # above the take-off point, from the drone's own height sensor; 0 = no ceiling
    max_height_m: float = Field(2.5, ge=0.0)
    nominal_speed_mps: float = 0.3

    @model_validator(mode="after")
    def _check(self) -> DroneLinkSettings:
        ids = [d.id for d in self.drones]
        if len(set(ids)) != len(ids):
            raise ValueError(f"RESIGHT_DRONE_LINK_DRONES has duplicate ids: {ids}")
        hosts = [d.host for d in self.drones]
        if len(set(hosts)) != len(hosts):
            raise ValueError(
                "RESIGHT_DRONE_LINK_DRONES: each drone needs its own host address "
                "(djitellopy matches replies by source address)"
            )
        for name in (
            "state_rate_hz",
            "stale_after_s",
            "keepalive_period_s",
            "mission_silence_s",
            "reconnect_period_s",
            "reconnect_after_stale_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"RESIGHT_DRONE_LINK_{name.upper()} must be > 0, got {v}")
        if self.keepalive_period_s >= 15.0:
            raise ValueError("RESIGHT_DRONE_LINK_KEEPALIVE_PERIOD_S must be < 15 s (the Tello's auto-land)")
        try:
            camera.camera_model(self.camera_file, self.camera_width_px, self.camera_height_px, self.camera_dfov_deg)
        except ValueError as exc:
            raise ValueError(f"RESIGHT_DRONE_LINK_CAMERA_FILE: {exc}") from None
        if any(lo >= hi for lo, hi in zip(self.fence_min_m, self.fence_max_m, strict=True)):
            raise ValueError("RESIGHT_DRONE_LINK_FENCE_MIN_M must be below FENCE_MAX_M on every axis")
        return self

    def camera_intrinsics(self) -> common_pb2.CameraIntrinsics:
        """The intrinsics (and distortion) each video frame carries."""
        return camera.intrinsics(self.camera_file, self.camera_width_px, self.camera_height_px, self.camera_dfov_deg)

    def limits(self) -> Limits:
        return Limits(
            max_move_m=self.max_move_m,
            max_speed_mps=self.max_speed_mps,
            max_hover_s=self.max_hover_s,
            min_takeoff_battery_pct=self.min_takeoff_battery_pct,
            fence_min_m=self.fence_min_m,
            fence_max_m=self.fence_max_m,
            geofence=self.geofence,
            max_height_m=self.max_height_m or None,
            pose_max_age_s=self.pose_max_age_s,
            nominal_speed_mps=self.nominal_speed_mps,
        )
