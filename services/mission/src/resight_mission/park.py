"""Clearing the deck (MissionCommand PARK): the drone on the rover's deck takes off, flies to its waiting
place on the floor and lands there, so another drone can come to the deck. Pure: poses in, the Tello
``go`` target out (the Tello's ``go x y z`` is in its body frame: x forward, y left, z up)."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from resight import geometry, vehicles

F64 = npt.NDArray[np.float64]

MAX_GO_M = 4.0  # farther than this is no waiting place beside the rover: refused by name
ARRIVED_M = 0.08  # nearer than this to the waiting place: no correcting go
MIN_GO_M = 0.20  # the SDK's go needs one axis at least this long


def go_target(position_m: F64, yaw_rad: float, wait_xy_m: tuple[float, float], height_m: float) -> F64:
    """The body-frame vector from the drone (world position, yaw) to ``height_m`` above its waiting place:
    d = R_z(yaw)ᵀ (p_wait − p); ValueError when it is farther than :data:`MAX_GO_M`."""
    d = np.array([wait_xy_m[0], wait_xy_m[1], height_m]) - np.asarray(position_m, dtype=np.float64)
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    body = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]])  # R_z(yaw)ᵀ d
    n = float(np.linalg.norm(body))
    if not math.isfinite(n) or n > MAX_GO_M:
        raise ValueError(f"waiting place {wait_xy_m} is {n:.2f} m from the drone (at most {MAX_GO_M:g} m)")
    return body


def can_go(target_m: F64) -> bool:
    """The Tello SDK's ``go`` refuses a target with every axis within ±:data:`MIN_GO_M` (its smallest move)."""
    return bool(np.any(np.abs(target_m) >= MIN_GO_M))


def resting_pose(position_m: F64, yaw_rad: float) -> F64:
    """Where a drone that landed on the floor at (x, y, yaw) waits: level, its body's centre at half its
    height above the floor (the nominal pose its next pre-flight searches from)."""
    return geometry.body_pose(float(position_m[0]), float(position_m[1]), vehicles.DRONE_HALF_H_M, yaw_rad)


def waiting_pose(place: tuple[float, float, float]) -> F64:
    """A waiting place (x, y, yaw; world) as the drone's T_world_body there."""
    return geometry.body_pose(place[0], place[1], vehicles.DRONE_HALF_H_M, place[2])
