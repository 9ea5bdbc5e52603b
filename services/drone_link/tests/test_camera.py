"""The Tello's 82.6° is its DIAGONAL field of view: the intrinsics must reproduce it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from resight import geometry
from resight_drone_link import camera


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
