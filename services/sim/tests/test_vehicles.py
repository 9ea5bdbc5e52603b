"""Rover odometry drift and depth noise, the drone's ToF over the deck vs the floor, carrying
the seated drone, Table I statistics, and lock-step determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest
from resight.geometry import wrap_angle
from resight_sim import bodies
from resight_sim.lockstep import SimConfig, Simulation
from resight_sim.rover import DepthParams, RoverModel, rgbd_noise
from resight_sim.world import World


def test_wheel_odometry_drift_after_10_m() -> None:
    rover = RoverModel("0", 0.0, 0.0, 0.0, np.random.default_rng(4))
    t = 0.0
    while rover.distance_m < 10.0:
        t += 0.02
        rover.set_wheel_speeds(0.5, 0.5)
        rover.step(0.02, t)
    assert rover.x == pytest.approx(rover.distance_m, abs=1e-6)  # truth drives straight
    odom_dist = math.hypot(rover.ox, rover.oy)
    # heading drift integrates to ~1°/m · 10 m; distance ~2 % long or short
    assert abs(math.degrees(wrap_angle(rover.oyaw))) == pytest.approx(10.0, abs=0.5)
    assert abs(odom_dist / 10.0 - 1.0) == pytest.approx(0.02, abs=0.004)
    err = math.hypot(rover.ox - rover.x, rover.oy - rover.y)
    assert err > 0.5  # visibly wrong (paper Fig. 5)


def test_rover_speed_limits_and_watchdog() -> None:
    rover = RoverModel("0", 0.0, 0.0, 0.0, np.random.default_rng(1))
    rover.set_wheel_speeds(5.0, 5.0)  # clamped to 0.8 m/s
    t = 0.0
    for _ in range(25):  # 0.5 s at 1 m/s² limit
        t += 0.02
        rover.step(0.02, t)
    assert rover.v_left == pytest.approx(0.5, abs=1e-9)
    for _ in range(100):
        t += 0.02
        rover.step(0.02, t)
    assert rover.v_left == 0.0 and rover.v_right == 0.0  # stopped: not renewed within 1 s


def test_depth_noise_grows_with_range_squared() -> None:
    rng = np.random.default_rng(0)
    p = DepthParams(speckle_p=0.0, dark_hole_p=0.0, far_start_m=10.0)
    rgb = np.full((200, 200, 3), 128, np.uint8)
    sd = {}
    for z in (1.0, 2.0, 4.0):
        _, d = rgbd_noise(rgb, np.full((200, 200), z, np.float32), rng, p)
        sd[z] = float(np.std(d[d > 0]))
        assert np.mean(d > 0) > 0.99
    assert sd[4.0] == pytest.approx(p.k_noise * 16, rel=0.1)
    assert sd[4.0] / sd[2.0] == pytest.approx(4.0, rel=0.15)
    # holes: beyond range, on dark surfaces, at depth edges
    z = np.full((100, 100), 2.0, np.float32)
    z[:, 50:] = 3.0
    z[:10] = 7.0
    dark = rgb[:100, :100].copy()
    dark[60:, :20] = 5
    _, d = rgbd_noise(dark, z, rng, DepthParams(speckle_p=0.0))
    assert np.all(d[:10] == 0)
    assert np.all(d[20:, 49:51] == 0)
    assert np.mean(d[60:, :20] == 0) > 0.5
    assert np.all(np.abs(d[20:60, 10:40] - 2.0) < 0.05)


def test_tof_over_deck_vs_floor(world: World) -> None:
    sim = Simulation(SimConfig(seed=7), world=world)
    d = sim.drone("0")
    assert d.tof_hit()[1] == "rover/0" and d.tof_hit()[0] == pytest.approx(0.0, abs=1e-3)
    assert sim.drone_run("0", "takeoff") == "ok"
    over_deck, hit = d.tof_hit()
    belly = d.pos[2] - bodies.DRONE_HALF_H_M
    assert hit == "rover/0"
    assert over_deck == pytest.approx(belly - bodies.DECK_TOP_M, abs=0.01)
    assert sim.drone_run("0", "forward 100") == "ok"
    over_floor, hit = d.tof_hit()
    belly = d.pos[2] - bodies.DRONE_HALF_H_M
    assert hit == ""
    assert over_floor == pytest.approx(belly, abs=0.01)
    assert over_floor - over_deck == pytest.approx(bodies.DECK_TOP_M, abs=0.03)
    # the SDK reading (cm, noisy) says the same
    state = dict(f.split(":", 1) for f in sim.drone_state_string("0").strip().rstrip(";").split(";"))
    assert abs(int(state["tof"]) / 100 - over_floor) < 0.05


def test_seated_drone_rides_with_the_rover_and_lands_back(world: World) -> None:
    sim = Simulation(SimConfig(seed=8), world=world)
    d = sim.drone("0")
    # the seat: drone camera 0 cm lateral, 4 cm up, 11 cm back from the rover camera, same direction
    rel = np.linalg.inv(sim.rover.T_world_camera) @ d.T_world_camera
    assert np.allclose(rel[:3, 3], (0.0, -0.04, -0.11), atol=1e-6) and np.allclose(rel[:3, :3], np.eye(3))
    for _ in range(60):
        sim.rover.set_wheel_speeds(0.3, 0.4)
        sim.step(1 / 30)
    assert np.allclose(d.T_world_body, sim.rover.seat_T_world, atol=1e-9)
    sim.rover.set_wheel_speeds(0.0, 0.0)
    assert sim.drone_run("0", "takeoff") == "ok"
    assert sim.drone_run("0", "land") == "ok"
    assert d.seated_on == "rover/0" and not d.flying
    for _ in range(30):
        sim.rover.set_wheel_speeds(0.3, 0.3)
        sim.step(1 / 30)
    rel = np.linalg.inv(sim.rover.T_world_base) @ d.T_world_body
    assert rel[2, 3] == pytest.approx(bodies.DECK_TOP_M + bodies.DRONE_HALF_H_M, abs=2e-3)


def test_locomotion_tilt_follows_acceleration(world: World) -> None:
    sim = Simulation(SimConfig(seed=9), world=world)
    sim.drone_run("0", "takeoff")
    d = sim.drone("0")
    pitches: list[float] = []
    rolls: list[float] = []
    sim.drone_run("0", "forward 100", on_step=lambda s: pitches.append(d.pitch))
    sim.drone_run("0", "left 100", on_step=lambda s: rolls.append(d.roll))
    p = np.array(pitches)
    # accelerate (nose down, +pitch), cruise (level), decelerate (nose up)
    assert p.max() > math.radians(5) and p.min() < -math.radians(5)
    assert int(np.argmax(p)) < int(np.argmin(p))
    assert np.max(np.abs(rolls)) > math.radians(5)


def test_forward_overshoots_backward_undershoots(world: World) -> None:
    for seed in range(6):
        sim = Simulation(SimConfig(seed=100 + seed), world=world)
        sim.drone_run("0", "takeoff")
        d = sim.drone("0")
        sim.drone_run("0", "forward 50")
        assert d.last_move is not None and d.last_move["flown"] > d.last_move["commanded"]
        sim.drone_run("0", "back 50")
        assert d.last_move["flown"] < d.last_move["commanded"]


def test_lockstep_is_deterministic(world: World) -> None:
    def run() -> tuple[np.ndarray, str, np.ndarray]:
        sim = Simulation(SimConfig(seed=21), world=world)
        sim.drone_run("0", "takeoff")
        sim.drone_run("0", "cw 45")
        for _ in range(20):
            sim.rover.set_wheel_speeds(0.2, 0.3)
            sim.step(0.05)
        _, depth, _ = sim.rover_rgbd()
        return sim.truth()["drone/0"], sim.drone_state_string("0"), depth

    a, b = run(), run()
    assert np.array_equal(a[0], b[0]) and a[1] == b[1] and np.array_equal(a[2], b[2])
