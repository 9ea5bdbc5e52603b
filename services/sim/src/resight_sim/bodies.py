"""Meshes of the dynamic bodies: the rover (chassis, wheels, camera, landing deck with guards) and
the drone (a Tello-sized body with propeller plates), in their own body frames.

Their dimensions are :mod:`resight.vehicles` (the one definition the tracker, the mission and the
dashboard read too), re-exported here for the simulator's modules.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from resight.vehicles import (
    DECK_CENTER_IN_BASE_M,
    DECK_FRONT_X_M,
    DECK_SIZE_M,
    DECK_TOP_M,
    DRONE_CAMERA_IN_BODY_M,
    DRONE_HALF_H_M,
    DRONE_SIZE_M,
    GUARD_HEIGHT_M,
    GUARD_THICK_M,
    ROVER_CAMERA_IN_BASE_M,
    ROVER_CAMERA_Z_M,
    ROVER_RADIUS_M,
    ROVER_TRACK_M,
    SEAT_IN_BASE_M,
    SEAT_OFFSET_FROM_CAMERA_M,
    TOF_IN_BODY_M,
    T_base_deck,
    T_base_seat,
)

from resight_sim import textures
from resight_sim.meshing import Quad, TextureFn, box_quads

F64 = npt.NDArray[np.float64]

__all__ = [
    "DECK_CENTER_IN_BASE_M",
    "DECK_FRONT_X_M",
    "DECK_SIZE_M",
    "DECK_TOP_M",
    "DRONE_CAMERA_IN_BODY_M",
    "DRONE_HALF_H_M",
    "DRONE_SIZE_M",
    "GUARD_HEIGHT_M",
    "GUARD_THICK_M",
    "ROVER_CAMERA_IN_BASE_M",
    "ROVER_CAMERA_Z_M",
    "ROVER_RADIUS_M",
    "ROVER_TRACK_M",
    "SEAT_IN_BASE_M",
    "SEAT_OFFSET_FROM_CAMERA_M",
    "TOF_IN_BODY_M",
    "T_base_deck",
    "T_base_seat",
    "drone_quads",
    "rover_quads",
]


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
