"""Settings of the ``sim`` service. Environment: ``RESIGHT_SIM_*``."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from resight_sim.camera import CameraEffects, DroneCameraConfig, lens
from resight_sim.conditions import Conditions


class SimSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="RESIGHT_SIM_", extra="ignore")

    seed: int = 0
    # the cameras' backend: gl = OpenGL rasteriser (Mesa llvmpipe on a CPU), raycast = Open3D's ray caster
    # (gl falls back to raycast, with one warning, when no GL context can be made)
    renderer: Literal["gl", "raycast"] = "gl"
    scene: Path | None = None  # None = the default room shipped with the package
    drones: int = Field(1, ge=0, le=9)
    rover_id: str = "0"
    time_scale: float = Field(1.0, gt=0.0, le=100.0)  # simulated seconds per wall-clock second
    tello_host: str = "127.0.0.1"  # drone i listens on 127.0.0.(1+i)
    tello_port: int = Field(9889, ge=0, le=65535)  # 0 = any free port (tests)
    camera_hz: float = Field(30.0, gt=0.0, le=60.0)  # rover RGB-D, simulated time
    truth_hz: float = Field(30.0, gt=0.0, le=200.0)
    state_hz: float = Field(10.0, gt=0.0, le=50.0)  # Tello state string
    video_fps: int = Field(30, ge=1, le=30)  # H.264 frames per second
    drone_render_hz: float = Field(30.0, gt=0.0, le=30.0)  # fresh drone-camera renders per second
    ugv_hz: float = Field(20.0, gt=0.0, le=100.0)  # UGV feedback
    serial: bool = True  # serve the UGV base on a serial line
    # the line: pty = a pseudo-terminal linked at resight.paths.rover_serial_link (a driver on this
    # machine); tcp = a TCP port on serial_host:serial_tcp_port, opened as socket://host:port (a driver
    # in another container or on another host)
    serial_link: Literal["pty", "tcp"] = "pty"
    serial_host: str = "127.0.0.1"
    serial_tcp_port: int = Field(7450, ge=0, le=65535)  # 0 = any free port (tests)
    # seat drone "0" by hand at start (the seed's placement error, as the lock-step evaluation and a
    # reset over the bus do), so the stack's first world is reproducible too; off = the nominal seat
    seat_by_hand: bool = False
    # the drone camera (resight_sim.camera): each a strength, off / nominal / harder
    camera_lens: Literal["off", "nominal", "harder"] = "nominal"  # off = the ideal 82.6° pinhole
    camera_file: Path | None = None  # a camera_info YAML for the simulated lens (wins over CAMERA_LENS)
    camera_auto_exposure: Literal["off", "nominal", "harder"] = "nominal"
    camera_white_balance: Literal["off", "nominal", "harder"] = "nominal"
    camera_vignetting: Literal["off", "nominal", "harder"] = "nominal"
    camera_noise: Literal["off", "nominal", "harder"] = "nominal"
    camera_motion_blur: Literal["off", "nominal", "harder"] = "off"  # off: the CPU budget (README)
    camera_rolling_shutter: Literal["off", "nominal", "harder"] = "off"
    # a calibration board prop (resight_sim.props): "chessboard:COLSxROWS:SQUARE_M" (inner corners),
    # placed 1 m in front of the rover's start at the drone camera's height; "" = none
    calibration_board: str = ""
    # the harder world (resight_sim.conditions), each off / nominal / harder; off = the former world
    lighting: Literal["off", "nominal", "harder"] = "off"  # the lamp that lit the mapping goes off, the room dims
    furniture: Literal["off", "nominal", "harder"] = "off"  # objects in the rover's view move or disappear
    hover_drift: Literal["off", "nominal", "harder"] = "off"  # drift grows with height and over low texture
    gusts: Literal["off", "nominal", "harder"] = "off"
    ground_effect: Literal["off", "nominal", "harder"] = "off"  # and the final drop onto the deck
    battery_sag: Literal["off", "nominal", "harder"] = "off"
    world_change_s: float = Field(0.25, ge=0.0)  # simulated s: the world changes (after the rover has mapped)

    def conditions(self) -> Conditions:
        """The harder world's conditions these settings describe."""
        return Conditions(
            self.lighting,
            self.furniture,
            self.hover_drift,
            self.gusts,
            self.ground_effect,
            self.battery_sag,
            self.world_change_s,
        )

    def drone_camera(self) -> DroneCameraConfig:
        """The drone camera these settings describe."""
        return DroneCameraConfig(
            lens(self.camera_lens, self.camera_file),
            CameraEffects(
                self.camera_auto_exposure,
                self.camera_white_balance,
                self.camera_vignetting,
                self.camera_noise,
                self.camera_motion_blur,
                self.camera_rolling_shutter,
            ),
        )
