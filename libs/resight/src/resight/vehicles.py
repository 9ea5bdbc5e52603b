"""The vehicles' geometry: one definition read by the simulator, the tracker, the mission and the
dashboard (and by the evaluations that score a landing).

Body frames: x forward, y left, z up. The rover's base frame sits on the ground midway between its
wheels; the drone's body frame at the centre of its body box. Cameras look along body x (OpenCV
axes: :data:`resight.geometry.R_BODY_CAMERA`).

Seat (paper IV.A, "(0 cm, 4 cm, 11 cm) compared to the camera"): the three numbers read as (lateral,
up, back) from the rover camera — the seated drone's camera is 0 cm to the side, 4 cm above and
11 cm behind the rover camera, looking the same way.

The figures describe the simulated rover and a Tello EDU; a real rover with other dimensions
overrides the mounting settings of each service (their defaults come from here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from resight.geometry import R_BODY_CAMERA, make_T

F64 = npt.NDArray[np.float64]

# --- drone (Tello EDU) -----------------------------------------------------------------------
DRONE_SIZE_M = (0.098, 0.093, 0.041)
DRONE_HALF_H_M = DRONE_SIZE_M[2] / 2
DRONE_CAMERA_IN_BODY_M = (DRONE_SIZE_M[0] / 2 + 0.0015, 0.0, 0.0)  # just in front of the nose
TOF_IN_BODY_M = (0.0, 0.0, -DRONE_HALF_H_M)  # the belly, looking down
DRONE_TAKEOFF_HEIGHT_M = 0.8  # a Tello's take-off climbs to about 80 cm

# --- rover ----------------------------------------------------------------------------------
DECK_SIZE_M = 0.30
DECK_TOP_M = 0.24
GUARD_HEIGHT_M = 0.01
GUARD_THICK_M = 0.01
SEAT_OFFSET_FROM_CAMERA_M = (-0.11, 0.0, 0.04)  # base axes: back, left, up
ROVER_CAMERA_Z_M = DECK_TOP_M + DRONE_HALF_H_M - SEAT_OFFSET_FROM_CAMERA_M[2]
ROVER_CAMERA_IN_BASE_M = (0.197, 0.0, ROVER_CAMERA_Z_M)
SEAT_IN_BASE_M = (
    ROVER_CAMERA_IN_BASE_M[0] + SEAT_OFFSET_FROM_CAMERA_M[0] - DRONE_CAMERA_IN_BODY_M[0],
    0.0,
    DECK_TOP_M + DRONE_HALF_H_M,
)
# The deck's front guard sits just under the seated drone's nose, out of its camera's view.
DECK_FRONT_X_M = SEAT_IN_BASE_M[0] + DRONE_SIZE_M[0] / 2 + 0.002 + GUARD_THICK_M
DECK_CENTER_IN_BASE_M = (DECK_FRONT_X_M - DECK_SIZE_M / 2, 0.0, DECK_TOP_M)
ROVER_TRACK_M = 0.26  # distance between the left and right wheels
ROVER_RADIUS_M = 0.26  # bounding sphere radius around (0, 0, 0.15)

# --- where a drone waits off the deck (several drones on one rover) ----------------------------------
# World frame with the rover at its start (x, y in m, yaw in rad; the drone on the floor): drone "1" waits
# beside the rover, level with its front, facing the way it does (its camera sees the room the rover
# mapped, so the pre-flight from the floor finds it there); drone "0", which starts on the deck, parks
# behind the rover on the same side. Each mission's waiting place is a setting; these are its defaults.
WAIT_PLACES_M: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("0", (-0.7, 0.8, 0.0)),
    ("1", (0.25, 0.75, 0.0)),
    ("2", (0.25, -0.75, 0.0)),
)


def wait_place(drone_id: str) -> tuple[float, float, float] | None:
    """Drone ``drone_id``'s default waiting place (x, y, yaw; world), None when it has none."""
    return dict(WAIT_PLACES_M).get(drone_id)


def T_base_seat() -> F64:
    """Nominal pose of the seated drone's body in the rover base frame."""
    return make_T(np.eye(3), SEAT_IN_BASE_M)


def T_base_deck() -> F64:
    """Deck centre (top surface) in the rover base frame, z up."""
    return make_T(np.eye(3), DECK_CENTER_IN_BASE_M)


def T_base_camera(camera_in_base_m: npt.ArrayLike = ROVER_CAMERA_IN_BASE_M) -> F64:
    """The rover camera (OpenCV axes) in the rover base frame."""
    return make_T(R_BODY_CAMERA, camera_in_base_m)


def T_body_camera(camera_in_body_m: npt.ArrayLike = DRONE_CAMERA_IN_BODY_M) -> F64:
    """The drone camera (OpenCV axes) in the drone body frame."""
    return make_T(R_BODY_CAMERA, camera_in_body_m)


@dataclass(frozen=True)
class DeckLanding:
    """Where a drone at rest sits on the deck (the paper's scoring, IV.C)."""

    error_m: float  # horizontal distance from the drone's centre to the deck's centre; guard → ≥ 0.15
    on_guard: bool  # its footprint overlaps a guard
    on_deck: bool  # its centre is over the 30 × 30 cm deck (and not below it)
    offset_m: tuple[float, float]  # in the deck frame (x forward, y left)


def deck_landing(T_world_deck: F64, position_world_m: npt.ArrayLike) -> DeckLanding:
    """Score a drone's resting position against the deck: a drone whose footprint overlaps a guard
    counts as 0.15 m (the paper's rule); one whose centre is off the deck has missed it."""
    p = (np.linalg.inv(T_world_deck) @ np.append(np.asarray(position_world_m, np.float64).reshape(3), 1.0))[:3]
    half = DECK_SIZE_M / 2
    inner = half - GUARD_THICK_M
    hx, hy = DRONE_SIZE_M[0] / 2, DRONE_SIZE_M[1] / 2
    on_deck = bool(abs(p[0]) <= half and abs(p[1]) <= half and p[2] >= -0.05)
    on_guard = bool(on_deck and (abs(p[0]) + hx > inner or abs(p[1]) + hy > inner))
    err = float(math.hypot(p[0], p[1]))
    if on_guard:
        err = max(err, 0.15)
    return DeckLanding(err, on_guard, on_deck, (float(p[0]), float(p[1])))
