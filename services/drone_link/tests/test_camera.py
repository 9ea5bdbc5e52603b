"""The Tello's camera model: the shipped calibration, a camera_info file, or the 82.6° DIAGONAL field of view."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from resight import geometry
from resight.camera_model import CameraModel, write_camera_info
from resight_drone_link import camera
from resight_drone_link.settings import DroneLinkSettings


def test_diagonal_fov_gives_the_tello_focal_length() -> None:
    intr = camera.intrinsics_from_dfov(960, 720, math.radians(camera.TELLO_DFOV_DEG))
    # closed form: hypot(960, 720) = 1200 → f = 600 / tan(41.3°)
    assert intr.fx == pytest.approx(600.0 / math.tan(math.radians(41.3)), rel=1e-12)
    assert intr.fx == pytest.approx(682.97, abs=0.01) and intr.fy == intr.fx
    assert (intr.cx, intr.cy) == (479.5, 359.5)
    # the corner pixel's ray makes half the diagonal FOV with the optical axis; the edge pixel's does not
    K_inv = np.linalg.inv(geometry.K_of(intr))
    corner = K_inv @ np.array([intr.cx + 480.0, intr.cy + 360.0, 1.0])
    half_diag = math.degrees(math.acos(corner[2] / np.linalg.norm(corner)))
    assert half_diag == pytest.approx(41.3, abs=1e-9)
    hfov = 2 * math.degrees(math.atan(480.0 / intr.fx))
    assert hfov == pytest.approx(70.2, abs=0.05)  # not 82.6


def test_bad_fov_is_refused() -> None:
    with pytest.raises(ValueError, match="diagonal field of view"):
        camera.intrinsics_from_dfov(960, 720, math.radians(190.0))
    with pytest.raises(ValueError, match="image size"):
        camera.intrinsics_from_dfov(0, 720, math.radians(82.6))


def test_default_camera_is_the_published_tello_calibration() -> None:
    """RESIGHT_DRONE_LINK_CAMERA_FILE=tello (default): clydemcqueen/tello_ros's 960 x 720 calibration, with
    its plumb_bob distortion on every frame; ``fov`` is the former pinhole."""
    s = DroneLinkSettings()
    intr = s.camera_intrinsics()
    assert (intr.width, intr.height) == (960, 720)
    assert (intr.fx, intr.fy, intr.cx, intr.cy) == (921.170702, 919.018377, 459.904354, 351.238301)
    assert intr.distortion_model == "plumb_bob"
    assert list(intr.distortion) == [-0.033458, 0.105152, 0.001256, -0.006647, 0.0]
    fov = DroneLinkSettings(camera_file="fov").camera_intrinsics()
    assert fov.fx == pytest.approx(682.97, abs=0.01) and not fov.distortion_model


def test_a_calibration_file_is_loaded_and_scaled_to_the_stream(tmp_path: Path) -> None:
    p = tmp_path / "mine.yaml"
    write_camera_info(CameraModel(1920, 1440, 1800.0, 1796.0, 965.0, 718.0, (-0.05, 0.08, 0.0, 0.001, 0.0)), p)
    intr = DroneLinkSettings(camera_file=str(p)).camera_intrinsics()
    assert (intr.width, intr.fx, intr.cx) == (960, 900.0, pytest.approx((965.0 + 0.5) / 2 - 0.5))
    assert list(intr.distortion) == [-0.05, 0.08, 0.0, 0.001, 0.0]


def test_a_bad_camera_file_is_refused_when_the_settings_are_built(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="RESIGHT_DRONE_LINK_CAMERA_FILE: .*nope.yaml: cannot read"):
        DroneLinkSettings(camera_file=str(tmp_path / "nope.yaml"))
    p = tmp_path / "wide.yaml"
    write_camera_info(CameraModel(1280, 720, 900.0, 900.0, 640.0, 360.0), p)
    with pytest.raises(ValueError, match="calibrated at 1280x720, the stream is 960x720"):
        DroneLinkSettings(camera_file=str(p))
