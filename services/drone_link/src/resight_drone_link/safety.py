"""Command validation and SDK text for one drone: pure, no I/O.

``plan(cmd, ctx, limits)`` turns a :class:`DroneCommand` (SI units) into the one Tello SDK text to send
and how long to wait for its answer, or raises :class:`Rejected` with a message that names the limit.
Nothing is sent for a rejected command. ``emergency`` is never rejected.

Limits checked, in this order: the SDK's own ranges (moves 20–500 cm, rotations 1–360°, ``go`` ±500 cm
at 10–100 cm/s and not all within ±20 cm), our configured limits (longest move, fastest speed, longest
hover), timing (take-off only when landed, everything else only when flying), battery for take-off,
the room's geofence from the tracker's pose estimate, and the ceiling from the drone's own height
sensor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from resight.commands import DIRECTIONS
from resight.v1 import drone_pb2

Kind = drone_pb2.DroneCommand.Kind

# SDK ranges (Tello SDK 2.0)
SDK_MOVE_CM = (20, 500)
SDK_ROTATE_DEG = (1, 360)
SDK_GO_CM = 500
SDK_GO_MIN_CM = 20
SDK_SPEED_CMPS = (10, 100)


class Rejected(ValueError):
    """A command refused before anything was sent; the message names the limit."""


@dataclass(frozen=True)
class Limits:
    max_move_m: float = 3.0
    max_speed_mps: float = 1.0
    max_hover_s: float = 60.0
    min_takeoff_battery_pct: float = 20.0
    # Geofence of the room, world frame (z up), metres; the target of every translation must lie inside.
    fence_min_m: tuple[float, float, float] = (-1.0, -3.0, 0.2)
    fence_max_m: tuple[float, float, float] = (6.0, 3.0, 2.4)
    geofence: bool = True
    # The ceiling from the drone's own height sensor (the state's ``h``, above the take-off point):
    # a climb past it is refused whatever the pose estimate says (an estimate that is wrong by a
    # metre must not fly the drone into the ceiling). None: no ceiling.
    max_height_m: float | None = 2.5
    # A pose estimate older than this does not count (the move is refused while the fence is on).
    pose_max_age_s: float = 1.0
    # Nominal speeds used to size the reply timeout of a motion.
    nominal_speed_mps: float = 0.3
    nominal_rate_radps: float = math.radians(30.0)
    reply_margin_s: float = 8.0
    takeoff_timeout_s: float = 20.0
    land_timeout_s: float = 15.0


@dataclass(frozen=True)
class Context:
    """What the link knows when the command arrives."""

    flying: bool
    battery_pct: float | None  # None when no fresh state
    state_stale: bool
    position_m: tuple[float, float, float] | None = None  # tracker's estimate, world frame
    yaw_rad: float | None = None
    pose_age_s: float = math.inf
    height_m: float = math.nan  # the drone's height above its take-off point (fresh state), NaN when unknown


@dataclass(frozen=True)
class Plan:
    """What to send: SDK text (None = nothing, e.g. hover handled by the link) and the reply timeout."""

    text: str | None
    timeout_s: float
    expect_reply: bool = True
    hover_s: float = 0.0


def _cm(value_m: float, what: str) -> int:
    if not math.isfinite(value_m * 100.0):  # 1e307 m is finite, its centimetres are not
        raise Rejected(f"{what} is not finite" if not math.isfinite(value_m) else f"{what} {value_m:g} m out of range")
    return int(round(value_m * 100.0))


def _check_fence(target: np.ndarray, limits: Limits) -> None:
    for i, n in enumerate("xyz"):
        lo, hi = limits.fence_min_m[i], limits.fence_max_m[i]
        if target[i] < lo:
            raise Rejected(f"geofence: target {n}={target[i]:.2f} m below {n}_min={lo:.2f} m")
        if target[i] > hi:
            raise Rejected(f"geofence: target {n}={target[i]:.2f} m beyond {n}_max={hi:.2f} m")


def _ceiling(dz_m: float, ctx: Context, limits: Limits) -> None:
    if limits.max_height_m is None or dz_m <= 0 or not math.isfinite(ctx.height_m):
        return
    if ctx.height_m + dz_m > limits.max_height_m:
        raise Rejected(
            f"ceiling: climbing {dz_m:.2f} m from {ctx.height_m:.2f} m above take-off (the drone's height "
            f"sensor) goes beyond max_height_m={limits.max_height_m:g} m"
        )


def _fence(displacement_body: np.ndarray, ctx: Context, limits: Limits) -> None:
    _ceiling(float(displacement_body[2]), ctx, limits)
    if not limits.geofence:
        return
    if ctx.position_m is None or ctx.yaw_rad is None or ctx.pose_age_s > limits.pose_max_age_s:
        age = "none" if ctx.position_m is None else f"{ctx.pose_age_s:.2f} s old"
        raise Rejected(f"geofence: no pose estimate younger than pose_max_age_s={limits.pose_max_age_s:g} s ({age})")
    c, s = math.cos(ctx.yaw_rad), math.sin(ctx.yaw_rad)
    d = displacement_body
    world = np.array([c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]])
    _check_fence(np.asarray(ctx.position_m, dtype=np.float64) + world, limits)


def plan(cmd: drone_pb2.DroneCommand, ctx: Context, limits: Limits) -> Plan:
    """The SDK text for ``cmd`` or :class:`Rejected` naming the limit it breaks."""
    kind = cmd.kind
    if kind == Kind.KIND_EMERGENCY:
        return Plan("emergency", 0.0, expect_reply=False)
    if kind == Kind.KIND_STREAM_ON:
        return Plan("streamon", limits.reply_margin_s)
    if kind == Kind.KIND_STREAM_OFF:
        return Plan("streamoff", limits.reply_margin_s)
    if kind == Kind.KIND_TAKEOFF:
        if ctx.flying:
            raise Rejected("take-off refused: already flying")
        if ctx.state_stale or ctx.battery_pct is None:
            raise Rejected("take-off refused: battery unknown (drone state is stale)")
        if ctx.battery_pct < limits.min_takeoff_battery_pct:
            raise Rejected(
                f"take-off refused: battery {ctx.battery_pct:.0f} % below "
                f"min_takeoff_battery_pct={limits.min_takeoff_battery_pct:.0f} %"
            )
        return Plan("takeoff", limits.takeoff_timeout_s)
    if kind == Kind.KIND_UNSPECIFIED or kind not in Kind.values():
        raise Rejected(f"unknown command kind {kind}")
    if not ctx.flying:
        raise Rejected(f"{Kind.Name(kind).removeprefix('KIND_').lower()} refused: not flying")
    if kind == Kind.KIND_LAND:
        return Plan("land", limits.land_timeout_s)
    if kind == Kind.KIND_HOVER:
        if not (math.isfinite(cmd.duration_s) and 0.0 <= cmd.duration_s <= limits.max_hover_s):
            raise Rejected(f"hover duration {cmd.duration_s:g} s outside 0..max_hover_s={limits.max_hover_s:g} s")
        return Plan(None, cmd.duration_s, expect_reply=False, hover_s=cmd.duration_s)
    if kind == Kind.KIND_MOVE:
        if cmd.direction not in DIRECTIONS:
            raise Rejected(f"move: unknown direction {cmd.direction}")
        word, unit = DIRECTIONS[cmd.direction]
        cm = _cm(cmd.distance_m, "move distance_m")
        if not SDK_MOVE_CM[0] <= cm <= SDK_MOVE_CM[1]:
            raise Rejected(
                f"move distance {cmd.distance_m:.3f} m outside the SDK range "
                f"{SDK_MOVE_CM[0] / 100:.2f}..{SDK_MOVE_CM[1] / 100:.2f} m"
            )
        if cmd.distance_m > limits.max_move_m:
            raise Rejected(f"move distance {cmd.distance_m:.2f} m beyond max_move_m={limits.max_move_m:g} m")
        _fence(np.asarray(unit) * (cm / 100.0), ctx, limits)
        timeout = limits.reply_margin_s + 2.0 * (cm / 100.0) / limits.nominal_speed_mps
        return Plan(f"{word} {cm}", timeout)
    if kind == Kind.KIND_ROTATE:
        if not math.isfinite(math.degrees(cmd.angle_rad)):  # 1e308 rad is finite, its degrees are not
            raise Rejected(f"rotate angle_rad {cmd.angle_rad:g} is not finite or out of range")
        deg = int(round(math.degrees(abs(cmd.angle_rad))))
        if not SDK_ROTATE_DEG[0] <= deg <= SDK_ROTATE_DEG[1]:
            raise Rejected(
                f"rotate angle {math.degrees(cmd.angle_rad):.1f}° outside the SDK range "
                f"{SDK_ROTATE_DEG[0]}..{SDK_ROTATE_DEG[1]}° (either sign)"
            )
        word = "ccw" if cmd.angle_rad > 0 else "cw"
        timeout = limits.reply_margin_s + 2.0 * math.radians(deg) / limits.nominal_rate_radps
        return Plan(f"{word} {deg}", timeout)
    if kind == Kind.KIND_GO:
        t = cmd.target_m
        xyz = [_cm(v, f"go target {n}") for v, n in ((t.x, "x"), (t.y, "y"), (t.z, "z"))]
        for v, n in zip(xyz, "xyz", strict=True):
            if abs(v) > SDK_GO_CM:
                raise Rejected(f"go target {n}={v / 100:.2f} m outside the SDK range ±{SDK_GO_CM / 100:.2f} m")
        if all(abs(v) <= SDK_GO_MIN_CM for v in xyz):
            raise Rejected(f"go target within ±{SDK_GO_MIN_CM / 100:.2f} m on every axis (SDK refuses it)")
        dist_m = math.sqrt(sum((v / 100.0) ** 2 for v in xyz))
        if dist_m > limits.max_move_m:
            raise Rejected(f"go distance {dist_m:.2f} m beyond max_move_m={limits.max_move_m:g} m")
        speed = _cm(cmd.speed_mps, "go speed_mps")
        if not SDK_SPEED_CMPS[0] <= speed <= SDK_SPEED_CMPS[1]:
            raise Rejected(
                f"go speed {cmd.speed_mps:.2f} m/s outside the SDK range "
                f"{SDK_SPEED_CMPS[0] / 100:.2f}..{SDK_SPEED_CMPS[1] / 100:.2f} m/s"
            )
        if cmd.speed_mps > limits.max_speed_mps:
            raise Rejected(f"go speed {cmd.speed_mps:.2f} m/s beyond max_speed_mps={limits.max_speed_mps:g} m/s")
        _fence(np.asarray(xyz, dtype=np.float64) / 100.0, ctx, limits)
        timeout = limits.reply_margin_s + 2.0 * dist_m / (speed / 100.0)
        return Plan(f"go {xyz[0]} {xyz[1]} {xyz[2]} {speed}", timeout)
    raise Rejected(f"unsupported command kind {Kind.Name(kind)}")
