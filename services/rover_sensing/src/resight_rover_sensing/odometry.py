"""Wheel odometry from the base's odometers (pure): midpoint integration of a differential drive."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from resight.geometry import make_T, rot_z

F64 = npt.NDArray[np.float64]


class WheelOdometer:
    """Integrates odometer readings (metres since the base started) into ``T_world_base``."""

    def __init__(self, track_m: float, x: float = 0.0, y: float = 0.0, yaw_rad: float = 0.0) -> None:
        if not track_m > 0:
            raise ValueError(f"track_m must be positive, got {track_m}")
        self.track_m = track_m
        self.x, self.y, self.yaw = x, y, yaw_rad
        self._last: tuple[float, float] | None = None

    def update(self, left_m: float, right_m: float) -> F64:
        if self._last is not None:
            dl, dr = left_m - self._last[0], right_m - self._last[1]
            ds, dth = (dl + dr) / 2.0, (dr - dl) / self.track_m
            mid = self.yaw + dth / 2.0
            self.x += ds * math.cos(mid)
            self.y += ds * math.sin(mid)
            self.yaw = math.remainder(self.yaw + dth, 2.0 * math.pi)
        self._last = (left_m, right_m)
        return self.T_world_base

    @property
    def T_world_base(self) -> F64:
        out: F64 = make_T(rot_z(self.yaw), (self.x, self.y, 0.0))
        return out


def twist_to_wheels(linear_mps: float, angular_radps: float, track_m: float) -> tuple[float, float]:
    """(left, right) wheel speeds of a body twist (angular counter-clockwise seen from above)."""
    h = track_m / 2.0
    return linear_mps - angular_radps * h, linear_mps + angular_radps * h
