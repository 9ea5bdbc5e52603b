"""The Tello's camera model: pure.

The Tello's 82.6° field of view is the DIAGONAL one (DJI's specification), so the focal length in
pixels is ``f = hypot(w, h) / 2 / tan(dfov / 2)``: 960 × 720 → f ≈ 683.0 px (a horizontal FOV of ≈ 70.2°).
Taking 82.6° as the horizontal FOV instead would give f ≈ 546.4 px, 20 % short. This matches the
simulator's ``resight_sim.lockstep.drone_intrinsics``.
"""

from __future__ import annotations

import math

from resight import geometry
from resight.v1 import common_pb2

TELLO_DFOV_DEG = 82.6


def intrinsics_from_dfov(width: int, height: int, dfov_rad: float) -> common_pb2.CameraIntrinsics:
    """Square-pixel pinhole intrinsics, principal point at the image centre, from the diagonal FOV."""
    if not (width > 0 and height > 0):
        raise ValueError(f"image size {width}x{height} must be positive")
    if not (math.isfinite(dfov_rad) and 0.0 < dfov_rad < math.pi):
        raise ValueError(f"diagonal field of view {math.degrees(dfov_rad):g}° outside 0..180°")
    f = math.hypot(width, height) / 2.0 / math.tan(dfov_rad / 2.0)
    return geometry.intrinsics(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)
