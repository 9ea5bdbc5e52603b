"""Geometry of the dynamic bodies: the rover (chassis, wheels, camera, landing deck with guards)
and the drone (a Tello-sized body with propeller plates), in their own body frames.

Body frames: x forward, y left, z up. The rover's base frame sits on the ground midway between
its wheels; the drone's body frame at the centre of its body box.

Seat (paper IV.A, "(0 cm, 4 cm, 11 cm) compared to the camera"): we read the three numbers as
(lateral, up, back) from the rover camera — the drone camera is 0 cm to the side, 4 cm above and
11 cm behind the rover camera, looking the same way (in the rover camera's OpenCV frame:
x = 0, y = -0.04, z = -0.11).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from resight.geometry import make_T

from resight_sim import textures
from resight_sim.meshing import Quad, TextureFn, box_quads

F64 = npt.NDArray[np.float64]

# --- drone ----------------------------------------------------------------------------------
DRONE_SIZE_M = (0.098, 0.093, 0.041)
DRONE_HALF_H_M = DRONE_SIZE_M[2] / 2
DRONE_CAMERA_IN_BODY_M = (DRONE_SIZE_M[0] / 2 + 0.0015, 0.0, 0.0)  # just in front of the nose
TOF_IN_BODY_M = (0.0, 0.0, -DRONE_HALF_H_M)  # the belly, looking down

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


def T_base_seat() -> F64:
    """Nominal pose of the seated drone's body in the rover base frame."""
    return make_T(np.eye(3), SEAT_IN_BASE_M)


def T_base_deck() -> F64:
    """Deck centre (top surface) in the rover base frame, z up."""
    return make_T(np.eye(3), DECK_CENTER_IN_BASE_M)


def rover_quads(rng: np.random.Generator, texel_m: float) -> list[Quad]:
    eye = np.eye(3)

    def col(rgb: tuple[int, int, int]) -> TextureFn:
        return lambda h, w: textures.solid(rng, h, w, rgb)

    t = min(texel_m, 0.005)
    q: list[Quad] = []
    q += box_quads((0, 0, 0.13), (0.40, 0.26, 0.14), eye, lambda h, w: textures.metal(rng, h, w), t, True, "chassis")
    for sx in (-0.13, 0.13):
        for sy in (-0.155, 0.155):
            q += box_quads((sx, sy, 0.06), (0.12, 0.05, 0.12), eye, col((35, 35, 35)), t, True, "wheel")
    deck_z = DECK_TOP_M - 0.02
    q += box_quads(
        (DECK_CENTER_IN_BASE_M[0], 0, deck_z),
        (DECK_SIZE_M, DECK_SIZE_M, 0.04),
        eye,
        lambda h, w: textures.carpet(rng, h, w),
        t,
        False,
        "deck",
    )
    half = DECK_SIZE_M / 2 - GUARD_THICK_M / 2
    gz = DECK_TOP_M + GUARD_HEIGHT_M / 2
    gc = col((230, 180, 30))
    cx = DECK_CENTER_IN_BASE_M[0]
    q += box_quads((cx + half, 0, gz), (GUARD_THICK_M, DECK_SIZE_M, GUARD_HEIGHT_M), eye, gc, t, False, "guard")
    q += box_quads((cx - half, 0, gz), (GUARD_THICK_M, DECK_SIZE_M, GUARD_HEIGHT_M), eye, gc, t, False, "guard")
    q += box_quads((cx, half, gz), (DECK_SIZE_M, GUARD_THICK_M, GUARD_HEIGHT_M), eye, gc, t, False, "guard")
    q += box_quads((cx, -half, gz), (DECK_SIZE_M, GUARD_THICK_M, GUARD_HEIGHT_M), eye, gc, t, False, "guard")
    # camera housing, its front face 1 mm behind the optical centre
    hx = ROVER_CAMERA_IN_BASE_M[0] - 0.001 - 0.01
    q += box_quads((hx, 0, ROVER_CAMERA_Z_M), (0.02, 0.09, 0.025), eye, col((20, 20, 25)), t, True, "camera")
    return q


def drone_quads(rng: np.random.Generator, texel_m: float) -> list[Quad]:
    eye = np.eye(3)
    t = min(texel_m, 0.003)
    q = box_quads(
        (0, 0, 0), DRONE_SIZE_M, eye, lambda h, w: textures.solid(rng, h, w, (225, 225, 220)), t, True, "body"
    )
    for sx in (-0.027, 0.027):
        for sy in (-0.027, 0.027):
            q += box_quads(
                (sx, sy, DRONE_HALF_H_M + 0.002),
                (0.04, 0.04, 0.004),
                eye,
                lambda h, w: textures.solid(rng, h, w, (40, 40, 45)),
                t,
                False,
                "prop",
            )
    return q
