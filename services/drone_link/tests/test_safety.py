"""Command validation: every refusal names its limit; accepted commands give the exact SDK text."""

from __future__ import annotations

import math

import pytest
from resight.v1 import common_pb2, drone_pb2
from resight_drone_link import safety

K = drone_pb2.DroneCommand
LIM = safety.Limits(fence_min_m=(-1.0, -2.0, 0.2), fence_max_m=(4.0, 2.0, 2.0))
FLYING = safety.Context(
    flying=True, battery_pct=80.0, state_stale=False, position_m=(0.0, 0.0, 1.0), yaw_rad=0.0, pose_age_s=0.1
)
LANDED = safety.Context(flying=False, battery_pct=80.0, state_stale=False)


def move(d: int, m: float) -> drone_pb2.DroneCommand:
    return K(kind=K.KIND_MOVE, direction=d, distance_m=m)  # type: ignore[arg-type]


def test_moves_to_sdk_text() -> None:
    assert safety.plan(move(K.DIRECTION_FORWARD, 0.5), FLYING, LIM).text == "forward 50"
    assert safety.plan(move(K.DIRECTION_LEFT, 1.004), FLYING, LIM).text == "left 100"
    assert safety.plan(move(K.DIRECTION_DOWN, 0.6), FLYING, LIM).text == "down 60"
    p = safety.plan(K(kind=K.KIND_ROTATE, angle_rad=math.radians(30)), FLYING, LIM)
    assert p.text == "ccw 30"
    assert safety.plan(K(kind=K.KIND_ROTATE, angle_rad=-math.pi / 2), FLYING, LIM).text == "cw 90"
    go = K(kind=K.KIND_GO, target_m=common_pb2.Vec3(x=1.0, y=-0.3, z=0.25), speed_mps=0.5)
    assert safety.plan(go, FLYING, LIM).text == "go 100 -30 25 50"


def test_long_moves_get_a_long_timeout() -> None:
    short = safety.plan(move(K.DIRECTION_FORWARD, 0.5), FLYING, LIM).timeout_s
    long = safety.plan(move(K.DIRECTION_FORWARD, 2.0), FLYING, LIM).timeout_s
    assert long > 7.0 and long - short == pytest.approx(2 * 1.5 / LIM.nominal_speed_mps)


@pytest.mark.parametrize(
    ("cmd", "ctx", "fragment"),
    [
        (move(K.DIRECTION_FORWARD, 0.1), FLYING, "SDK range 0.20..5.00 m"),
        (move(K.DIRECTION_FORWARD, 3.5), FLYING, "max_move_m=3"),
        (move(K.DIRECTION_FORWARD, 4.5), FLYING, "max_move_m"),
        (move(K.DIRECTION_FORWARD, math.nan), FLYING, "not finite"),
        (move(K.DIRECTION_UNSPECIFIED, 0.5), FLYING, "unknown direction"),
        (move(K.DIRECTION_FORWARD, 0.5), LANDED, "not flying"),
        (K(kind=K.KIND_LAND), LANDED, "land refused: not flying"),
        (K(kind=K.KIND_TAKEOFF), FLYING, "already flying"),
        (K(kind=K.KIND_ROTATE, angle_rad=math.radians(400)), FLYING, "1..360"),
        (K(kind=K.KIND_ROTATE, angle_rad=0.001), FLYING, "1..360"),
        (K(kind=K.KIND_HOVER, duration_s=120), FLYING, "max_hover_s=60"),
        (K(kind=K.KIND_GO, target_m=common_pb2.Vec3(x=0.1, y=0.1, z=0.1), speed_mps=0.5), FLYING, "±0.20"),
        (K(kind=K.KIND_GO, target_m=common_pb2.Vec3(x=1.0), speed_mps=2.0), FLYING, "0.10..1.00 m/s"),
        (K(kind=K.KIND_GO, target_m=common_pb2.Vec3(x=5.5), speed_mps=0.5), FLYING, "±5.00 m"),
        (K(kind=K.KIND_UNSPECIFIED), FLYING, "unknown command kind"),
    ],
)
def test_refusals_name_the_limit(cmd: drone_pb2.DroneCommand, ctx: safety.Context, fragment: str) -> None:
    with pytest.raises(safety.Rejected, match=fragment.replace(".", r"\.").replace("+", r"\+")):
        safety.plan(cmd, ctx, LIM)


def test_takeoff_battery_and_stale_state() -> None:
    assert safety.plan(K(kind=K.KIND_TAKEOFF), LANDED, LIM).text == "takeoff"
    low = safety.Context(flying=False, battery_pct=12.0, state_stale=False)
    with pytest.raises(safety.Rejected, match="battery 12 % below min_takeoff_battery_pct=20 %"):
        safety.plan(K(kind=K.KIND_TAKEOFF), low, LIM)
    stale = safety.Context(flying=False, battery_pct=None, state_stale=True)
    with pytest.raises(safety.Rejected, match="stale"):
        safety.plan(K(kind=K.KIND_TAKEOFF), stale, LIM)


def test_geofence_uses_pose_and_yaw() -> None:
    # facing +y (yaw 90°): "forward 2.5 m" goes to y = 2.5 > y_max = 2
    ctx = safety.Context(
        flying=True,
        battery_pct=80.0,
        state_stale=False,
        position_m=(0.0, 0.0, 1.0),
        yaw_rad=math.pi / 2,
        pose_age_s=0.1,
    )
    with pytest.raises(safety.Rejected, match="target y=2.50 m beyond y_max=2.00 m"):
        safety.plan(move(K.DIRECTION_FORWARD, 2.5), ctx, LIM)
    # the same move facing +x is inside (x = 2.5 < 4)
    assert safety.plan(move(K.DIRECTION_FORWARD, 2.5), FLYING, LIM).text == "forward 250"
    # down 0.9 m from z = 1.0 → 0.1 < z_min 0.2
    with pytest.raises(safety.Rejected, match="target z=0.10 m below z_min=0.20 m"):
        safety.plan(move(K.DIRECTION_DOWN, 0.9), FLYING, LIM)
    # left with yaw 90° is -x: from x = 0 by 1.5 m → -1.5 < -1
    with pytest.raises(safety.Rejected, match="x=-1.50 m below x_min=-1.00"):
        safety.plan(move(K.DIRECTION_LEFT, 1.5), ctx, LIM)


def test_geofence_needs_a_fresh_pose() -> None:
    old = safety.Context(
        flying=True,
        battery_pct=80.0,
        state_stale=False,
        position_m=(0.0, 0.0, 1.0),
        yaw_rad=0.0,
        pose_age_s=5.0,
    )
    with pytest.raises(safety.Rejected, match="pose_max_age_s=1 s"):
        safety.plan(move(K.DIRECTION_FORWARD, 0.5), old, LIM)
    none = safety.Context(flying=True, battery_pct=80.0, state_stale=False)
    with pytest.raises(safety.Rejected, match="none"):
        safety.plan(move(K.DIRECTION_FORWARD, 0.5), none, LIM)
    # rotations need no pose
    assert safety.plan(K(kind=K.KIND_ROTATE, angle_rad=1.0), none, LIM).text == "ccw 57"


def test_emergency_always_goes_through() -> None:
    for ctx in (LANDED, FLYING, safety.Context(flying=False, battery_pct=None, state_stale=True)):
        p = safety.plan(K(kind=K.KIND_EMERGENCY), ctx, LIM)
        assert p.text == "emergency" and not p.expect_reply


def test_the_ceiling_comes_from_the_drones_height_sensor_not_the_estimate() -> None:
    # the estimate says 0.0 m (a tracker fooled onto the floor) while the drone is 2.1 m above take-off
    fooled = safety.Context(
        flying=True, battery_pct=80.0, state_stale=False, position_m=(1.7, 0.3, 0.0), yaw_rad=0.0,
        pose_age_s=0.1, height_m=2.1,
    )  # fmt: skip
    lim = safety.Limits(geofence=True, max_height_m=2.5)
    with pytest.raises(safety.Rejected, match=r"ceiling: climbing 0\.50 m from 2\.10 m .* max_height_m=2\.5 m"):
        safety.plan(move(K.DIRECTION_UP, 0.5), fooled, lim)
    go_up = K(kind=K.KIND_GO, target_m=common_pb2.Vec3(x=-0.38, y=-0.29, z=1.51), speed_mps=0.5)
    with pytest.raises(safety.Rejected, match="ceiling"):
        safety.plan(go_up, fooled, lim)
    # the same climb with the geofence off still meets the ceiling; below it, it goes
    with pytest.raises(safety.Rejected, match="ceiling"):
        safety.plan(move(K.DIRECTION_UP, 0.5), fooled, safety.Limits(geofence=False, max_height_m=2.5))
    assert safety.plan(move(K.DIRECTION_UP, 0.3), fooled, lim).text == "up 30"
    # down is never refused by the ceiling; no height (stale state) or no ceiling: nothing to check
    no_fence = safety.Limits(geofence=False, max_height_m=2.5)
    assert safety.plan(move(K.DIRECTION_DOWN, 0.5), fooled, no_fence).text == "down 50"
    unknown = safety.Context(flying=True, battery_pct=80.0, state_stale=False, position_m=(0, 0, 1.0), yaw_rad=0.0,
                             pose_age_s=0.1)  # fmt: skip
    assert safety.plan(move(K.DIRECTION_UP, 0.5), unknown, lim).text == "up 50"
    assert safety.plan(move(K.DIRECTION_UP, 0.5), fooled, safety.Limits(max_height_m=None)).text == "up 50"
