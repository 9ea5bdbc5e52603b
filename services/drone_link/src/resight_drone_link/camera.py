"""The Tello's camera model: pure.

Which model drone_link attaches to every video frame (``RESIGHT_DRONE_LINK_CAMERA_FILE``):

- ``tello`` (default): a published calibration of a real Tello at 960 × 720 (``tello_960x720.yaml`` next
  to this module: clydemcqueen/tello_ros, fx 921.2, fy 919.0, plumb_bob k1 −0.033, k2 0.105); Tellos
  differ from unit to unit, so calibrate yours (``resight calibrate camera``) and point the setting at it;
- a path: a ROS ``camera_info`` YAML file (what ``resight calibrate camera`` writes);
- ``fov``: the pinhole of the field of view alone, no distortion (the former default). The Tello's 82.6° is
  the DIAGONAL field of view (DJI's specification), so ``f = hypot(w, h) / 2 / tan(dfov / 2)``: 960 × 720 →
  f ≈ 683.0 px (a horizontal FOV of ≈ 70.2°); taking 82.6° as the horizontal FOV would give f ≈ 546.4 px.
  Real calibrations give 680–920 px and all have radial distortion, so this is wrong on a real drone.

A calibration made at another resolution of the same aspect ratio is scaled to the stream's size.
"""

from __future__ import annotations

import math
from pathlib import Path

from resight import geometry
from resight.camera_model import CameraFileError, CameraModel, read_camera_info
from resight.v1 import common_pb2

TELLO_DFOV_DEG = 82.6
TELLO_CAMERA_FILE = Path(__file__).with_name("tello_960x720.yaml")


def intrinsics_from_dfov(width: int, height: int, dfov_rad: float) -> common_pb2.CameraIntrinsics:
    """Square-pixel pinhole intrinsics, principal point at the image centre, from the diagonal FOV."""
    if not (width > 0 and height > 0):
        raise ValueError(f"image size {width}x{height} must be positive")
    if not (math.isfinite(dfov_rad) and 0.0 < dfov_rad < math.pi):
        raise ValueError(f"diagonal field of view {math.degrees(dfov_rad):g}° outside 0..180°")
    f = math.hypot(width, height) / 2.0 / math.tan(dfov_rad / 2.0)
    return geometry.intrinsics(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)


def camera_model(camera_file: str, width: int, height: int, dfov_deg: float = TELLO_DFOV_DEG) -> CameraModel:
    """The camera a setting names (``tello``, ``fov`` or a camera_info path) at the stream's size;
    ValueError (CameraFileError for a file) naming what is wrong."""
    if camera_file == "fov":
        return CameraModel.from_intrinsics(intrinsics_from_dfov(width, height, math.radians(dfov_deg)), "tello_fov")
    model = read_camera_info(TELLO_CAMERA_FILE if camera_file == "tello" else Path(camera_file))
    if (model.width, model.height) == (width, height):
        return model
    s = width / model.width
    if abs(height - model.height * s) > 0.5:
        raise CameraFileError(
            f"{camera_file}: calibrated at {model.width}x{model.height}, the stream is {width}x{height} "
            "(another aspect ratio: calibrate at the stream's size)"
        )
    return model.scaled(s)


def intrinsics(
    camera_file: str, width: int, height: int, dfov_deg: float = TELLO_DFOV_DEG
) -> common_pb2.CameraIntrinsics:
    """What each video frame carries: fx, fy, cx, cy and, for a distorting lens, plumb_bob's coefficients."""
    return camera_model(camera_file, width, height, dfov_deg).intrinsics()
