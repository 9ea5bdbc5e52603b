"""Rover odometry drift and depth noise, the drone's ToF over the deck vs the floor, carrying
the seated drone, Table I statistics, and lock-step determinism."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest
from resight.geometry import wrap_angle
from resight_sim import bodies, kernels
from resight_sim.lockstep import SimConfig, Simulation
from resight_sim.rover import DepthParams, RgbdSensor, RoverModel, rgbd_noise
from resight_sim.world import World

F32 = npt.NDArray[np.float32]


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


def _depth_noise_reference(
    rgb: npt.NDArray[np.uint8], z: npt.NDArray[np.float32], tab_n: F32, tab_u: F32, offset: int, p: DepthParams
) -> tuple[npt.NDArray[np.uint8], F32]:
    """The sensor model pixel by pixel as ``kernels.depth_noise`` had it before it worked a row at a
    time (whole-array numpy here), in the same precisions: float32 depth differences, every other
    sum and test in float64. Pixel i uses table entries offset + 3i (+0, +1, +2), wrapping round."""
    h, w = z.shape
    mask = len(tab_n) - 1
    k0 = (offset + 3 * np.arange(h * w).reshape(h, w)) & mask
    u, u_rgb, u_speckle = (tab_u[(k0 + c) & mask].astype(np.float64) for c in range(3))
    amp = int(p.rgb_noise * 2)
    n = (u_rgb * (2 * amp + 1)).astype(np.int64) - amp if amp > 0 else np.zeros((h, w), np.int64)
    col = np.clip(rgb.astype(np.int64) + n[..., None], 0, 255).astype(np.uint8)
    luma = 0.299 * rgb[..., 0].astype(np.float64) + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]
    d = z.astype(np.float64)
    edge = np.zeros((h, w), bool)
    for a, b, sa, sb in (
        (z[:, :-1], z[:, 1:], np.s_[:, :-1], np.s_[:, 1:]),
        (z[:-1], z[1:], np.s_[:-1], np.s_[1:]),
    ):
        jump = np.abs(b - a).astype(np.float64) > p.edge_rel * np.minimum(a, b).astype(np.float64)
        edge[sa] |= jump
        edge[sb] |= jump
    far = (d - p.far_start_m) / max(p.max_range_m - p.far_start_m, 1e-6)
    v = d + tab_n[k0].astype(np.float64) * p.k_noise * d * d
    hole = (
        (d < p.min_range_m)
        | (d > p.max_range_m)
        | edge
        | ((luma < p.dark_luma) & (u < p.dark_hole_p))
        | ((d > p.far_start_m) & (u < 0.9 * np.minimum(1.0, far)))
        | (u_speckle < p.speckle_p)
        | (v < p.min_range_m)
        | (v > p.max_range_m)
    )
    out = np.where(hole, 0.0, np.rint(v * 1000.0) / 1000.0).astype(np.float32)
    return col, out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_depth_noise_is_the_per_pixel_model(seed: int) -> None:
    """The row-at-a-time kernel gives the previous per-pixel model's frame bit for bit (colour,
    metres, and millimetres = metres x 1000), on frames with every kind of hole: out of range,
    depth edges (steps, a ramp, nothing hit), dark surfaces, the far fade-out, speckle, and a short
    table that wraps round within a frame and within a row."""
    rng = np.random.default_rng(seed)
    h, w = 96, 128
    z = np.repeat(np.repeat(rng.uniform(0.0, 7.0, (6, 8)), 16, axis=0), 16, axis=1).astype(np.float32)
    z[:, :40] = np.linspace(0.3, 6.5, 40, dtype=np.float32)  # a smooth ramp through both range limits
    z[rng.random((h, w)) < 0.02] = 0.0  # nothing hit
    z += rng.normal(0.0, 0.002, (h, w)).astype(np.float32) * (z > 0)
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    rgb[rng.random((h, w)) < 0.3] //= 16  # dark
    tab_n = rng.standard_normal(1 << 10, dtype=np.float32)
    tab_u = rng.random(1 << 10, dtype=np.float32)
    p = DepthParams(speckle_p=0.05) if seed == 2 else DepthParams()
    for offset, pp in ((0, p), (int(rng.integers(0, 1 << 10)), p), (1000, DepthParams(rgb_noise=0.0))):
        out, mm, col = np.empty((h, w), np.float32), np.empty((h, w), np.uint16), np.empty_like(rgb)
        args = (pp.min_range_m, pp.max_range_m, pp.k_noise, pp.edge_rel, pp.dark_luma, pp.dark_hole_p)
        kernels.depth_noise(
            z, rgb, tab_n, tab_u, offset, int(pp.rgb_noise * 2), *args, pp.far_start_m, pp.speckle_p, out, mm, col
        )
        ref_col, ref_out = _depth_noise_reference(rgb, z, tab_n, tab_u, offset, pp)
        assert np.array_equal(col, ref_col)
        assert np.array_equal(out.view(np.uint32), ref_out.view(np.uint32))
        assert np.array_equal(mm, np.round(ref_out * 1000.0).astype(np.uint16))
        assert 0.1 < np.mean(out == 0) < 0.9  # the frame has holes and depth


def test_sensor_frame_in_millimetres_is_the_frame_in_metres() -> None:
    rgb = np.random.default_rng(5).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    z = np.full((48, 64), 2.5, np.float32)
    z[:, 32:] = 4.8
    col_m, metres = RgbdSensor(np.random.default_rng(3))(rgb, z)
    col_mm, mm = RgbdSensor(np.random.default_rng(3)).frame_mm(rgb, z)
    assert mm.dtype == np.uint16 and np.array_equal(col_m, col_mm)
    assert np.array_equal(mm, np.round(metres * 1000.0).astype(np.uint16)) and np.any(mm == 0) and np.any(mm > 0)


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
