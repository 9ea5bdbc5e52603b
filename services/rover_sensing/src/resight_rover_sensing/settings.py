"""Settings of rover_sensing (environment ``RESIGHT_ROVER_SENSING_*``)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict
from resight import vehicles


class RoverSensingSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="RESIGHT_ROVER_SENSING_", extra="ignore")

    rover_id: str = "0"
    source: Literal["sim", "tum", "realsense"] = "sim"
    tum_dir: Path | None = None  # with source=tum
    tum_rate_hz: float = Field(5.0, gt=0.0)  # playback rate of a TUM folder, Hz
    base: Literal["serial", "none"] = "serial"
    # the base's serial port: a device or a pyserial URL (socket://host:port, rfc2217://host:port);
    # default: resight.paths.rover_serial_link(id)
    serial_port: str | None = None
    baudrate: int = 115200
    track_m: float = Field(vehicles.ROVER_TRACK_M, gt=0.0)  # wheel track, metres
    camera_in_base_m: tuple[float, float, float] = vehicles.ROVER_CAMERA_IN_BASE_M  # camera origin on the base, metres
    max_linear_mps: float = Field(0.8, gt=0.0)
    max_angular_radps: float = Field(3.0, gt=0.0)
    keyframe_distance_m: float = Field(0.3, gt=0.0)
    keyframe_angle_deg: float = Field(12.0, gt=0.0)
    relocalize: bool = True
    planar_base: bool | None = None  # default: True with a serial base
    local_map: bool = True  # keep a map here for rendering without a renderer
    voxel_m: float = Field(0.01, ge=0.002, le=0.2)
    render_timeout_s: float = Field(1.0, gt=0.0)
    store_timeout_s: float = Field(5.0, gt=0.0)
    # the camera for viewers (keys.rover_preview): made only while someone subscribes
    preview_hz: float = Field(10.0, gt=0.0, le=60.0)
    preview_max_side_px: int = Field(640, ge=16, le=4096)  # colour, JPEG
    preview_depth_max_side_px: int = Field(320, ge=16, le=4096)  # depth, 16-bit PNG, nearest
    preview_jpeg_quality: int = Field(80, ge=10, le=100)

    @model_validator(mode="after")
    def _tum_needs_dir(self) -> RoverSensingSettings:
        if self.source == "tum":
            if self.tum_dir is None:
                raise ValueError("RESIGHT_ROVER_SENSING_TUM_DIR is required with SOURCE=tum")
            if not self.tum_dir.is_dir():
                raise ValueError(f"RESIGHT_ROVER_SENSING_TUM_DIR: {str(self.tum_dir)!r} is not a folder")
        return self
