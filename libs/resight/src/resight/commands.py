"""What a :class:`resight.v1.drone_pb2.DroneCommand` asks of the drone: one table of directions and
the motion a command commands, as the Tello SDK flies it (whole centimetres and degrees).

drone_link turns commands into SDK text with the same table; the tracker's locomotion model starts
from :func:`commanded_motion` of each command drone_link sent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from resight import vehicles
from resight.v1 import drone_pb2

F64 = npt.NDArray[np.float64]
Kind = drone_pb2.DroneCommand.Kind
Direction = drone_pb2.DroneCommand.Direction

# Body-frame unit vector of each direction (x forward, y left, z up) and its SDK word.
DIRECTIONS: dict[int, tuple[str, tuple[float, float, float]]] = {
    Direction.DIRECTION_FORWARD: ("forward", (1.0, 0.0, 0.0)),
    Direction.DIRECTION_BACK: ("back", (-1.0, 0.0, 0.0)),
    Direction.DIRECTION_LEFT: ("left", (0.0, 1.0, 0.0)),
    Direction.DIRECTION_RIGHT: ("right", (0.0, -1.0, 0.0)),
    Direction.DIRECTION_UP: ("up", (0.0, 0.0, 1.0)),
    Direction.DIRECTION_DOWN: ("down", (0.0, 0.0, -1.0)),
}

TAKEOFF_DURATION_S = 4.0  # a Tello's take-off climb, about

# The kinds of command that move the drone (the others land, hover, stop or switch the video).
MOTION_KINDS = frozenset({Kind.KIND_TAKEOFF, Kind.KIND_MOVE, Kind.KIND_GO, Kind.KIND_ROTATE})


@dataclass(frozen=True)
class CommandedMotion:
    """A command's displacement in the body frame at its start (m), its yaw change (rad, positive
    counter-clockwise) and, when known, how long it takes (s)."""

    displacement_body_m: F64
    yaw_rad: float
    duration_s: float | None = None


def _cm(v_m: float) -> float:
    if not math.isfinite(v_m * 100.0):
        raise ValueError(f"command distance {v_m:g} m is not finite or out of range")
    return round(v_m * 100.0) / 100.0


def commanded_motion(
    cmd: drone_pb2.DroneCommand, takeoff_height_m: float = vehicles.DRONE_TAKEOFF_HEIGHT_M
) -> CommandedMotion | None:
    """The motion ``cmd`` commands, rounded as the SDK text carries it; None for a command without
    one (land, hover, emergency, video)."""
    if cmd.kind == Kind.KIND_TAKEOFF:
        return CommandedMotion(np.array([0.0, 0.0, takeoff_height_m]), 0.0, TAKEOFF_DURATION_S)
    if cmd.kind == Kind.KIND_MOVE and cmd.direction in DIRECTIONS:
        unit = np.asarray(DIRECTIONS[cmd.direction][1], dtype=np.float64)
        return CommandedMotion(unit * _cm(cmd.distance_m), 0.0)
    if cmd.kind == Kind.KIND_GO:
        t = cmd.target_m
        return CommandedMotion(np.array([_cm(t.x), _cm(t.y), _cm(t.z)]), 0.0)
    if cmd.kind == Kind.KIND_ROTATE and math.isfinite(math.degrees(cmd.angle_rad)):
        return CommandedMotion(np.zeros(3), math.radians(round(math.degrees(cmd.angle_rad))))
    return None
