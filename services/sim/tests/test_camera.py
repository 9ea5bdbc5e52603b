"""The drone camera as a camera of its own: each effect visibly does what it claims, against closed forms."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from resight import calibration
from resight.camera_model import CameraModel, read_camera_info
from resight_sim import props
from resight_sim.camera import (
    TELLO_HARDER,
    TELLO_ROS,
    CameraEffects,
    DroneCamera,
    DroneCameraConfig,
    ideal_tello,
    render_intrinsics,
)
from resight_sim.lockstep import SimConfig, Simulation, drone_intrinsics
from resight_sim.world import World

BOARD = props.BoardSpec(9, 6, 0.04)
OFF = CameraEffects.off()


def _sim(world: World, camera: DroneCameraConfig, board: bool = True) -> Simulation:
    return Simulation(SimConfig(seed=0, camera=camera, board=BOARD if board else None), world=world)


def _corners(rgb: np.ndarray) -> np.ndarray:
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    c = calibration.find_chessboard(gray, calibration.Board("chessboard", BOARD.cols, BOARD.rows, BOARD.square_m))
    assert c is not None, "board not found"
    return c.reshape(-1, 2)


def test_distortion_puts_the_board_corners_where_the_lens_projects_them(world: World) -> None:
    """The rendered picture bends as the plumb_bob model says: the board's corners are found within
    0.3 px of the lens's projection, while the pinhole projection of the same corners is pixels away
    (a straight edge near the picture's border is bent by that much)."""
    sim = _sim(world, DroneCameraConfig(TELLO_HARDER, OFF))
    m = TELLO_HARDER
    pinhole_model = CameraModel(960, 720, m.fx, m.fy, m.cx, m.cy)
    bent = []
    for rgb, T_cb in sim.board_views("0", 4, seed=3):
        found = _corners(rgb)
        pc = BOARD.corners_board() @ T_cb[:3, :3].T + T_cb[:3, 3]
        err = found - m.project(pc)
        # no bias; the spread is the rasteriser's aliasing (no anti-aliasing) seen by the corner finder
        assert np.abs(err.mean(0)).max() < 0.1 and np.sqrt(np.mean(np.sum(err**2, 1))) < 0.6
        bent.append(np.abs(found - pinhole_model.project(pc)).max())
    assert min(bent) > 2.0 and max(bent) > 4.0  # the lens moves the outer corners by pixels


def test_the_distorted_picture_has_no_black_corners(world: World) -> None:
    for model in (TELLO_ROS, TELLO_HARDER):
        r = render_intrinsics(model)
        assert r.fx <= model.fx and r.fy <= model.fy
        sim = _sim(world, DroneCameraConfig(model, OFF), board=False)
        rgb = sim.drone_image("0")
        for v, u in ((0, 0), (0, 959), (719, 0), (719, 959)):
            assert rgb[v, u].max() > 0, (model.name, u, v)


def test_ideal_camera_is_the_former_pinhole_picture(world: World) -> None:
    sim = _sim(world, DroneCameraConfig.ideal(), board=False)
    d = sim.drone("0")
    want = world.render_rgb(d.T_world_camera, drone_intrinsics(), exclude=(d.name,))
    assert np.array_equal(sim.drone_image("0"), want)
    assert sim.drone_intrinsics == drone_intrinsics()


@pytest.mark.parametrize("model", [TELLO_ROS, TELLO_HARDER], ids=["nominal", "harder"])
def test_calibration_from_simulated_frames_recovers_the_camera(
    world: World, tmp_path: Path, model: CameraModel
) -> None:
    """Item 4: the drone in front of the board at 20 seeded poses, frames from the sim's camera path
    (lens and every sensor effect at nominal), ``resight calibrate camera`` on them: fx, fy, cx, cy within 1 %."""
    sim = _sim(world, DroneCameraConfig(model, CameraEffects()))
    for k, (rgb, _) in enumerate(sim.board_views("0", 20, seed=1)):
        cv2.imwrite(str(tmp_path / f"view{k:02d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    out = tmp_path / "tello.yaml"
    args = argparse.Namespace(images=tmp_path, board="chessboard:9x6:0.04", out=out, name="sim", json=True)
    assert calibration.run(args) == 0
    got = read_camera_info(out)
    assert (got.width, got.height, got.name) == (960, 720, "sim")
    for k in ("fx", "fy", "cx", "cy"):
        assert getattr(got, k) == pytest.approx(getattr(model, k), rel=0.01), k
    # the lens too: over the picture its distortion (pixels moved away from the pinhole) within a pixel
    rays = np.stack(np.meshgrid(np.linspace(-0.45, 0.45, 7), np.linspace(-0.35, 0.35, 5), [1.0]), -1).reshape(-1, 3)

    def bend(c: CameraModel) -> np.ndarray:
        return c.project(rays) - CameraModel(c.width, c.height, c.fx, c.fy, c.cx, c.cy).project(rays)

    assert np.abs(bend(got) - bend(model)).max() < 1.0


def _planes(y: float, h: int = 72, w: int = 96) -> np.ndarray:
    p = np.full((h * 3 // 2, w), 128, np.uint8)
    p[:h] = int(y)
    return p


def _cam(**strengths: str) -> DroneCamera:
    small = ideal_tello().scaled(0.1)
    return DroneCamera(
        DroneCameraConfig(small, CameraEffects(**{**OFF.__dict__, **strengths})), np.random.default_rng(5)
    )


def test_auto_exposure_follows_the_scene_with_its_lag() -> None:
    """A dark scene is brought up to the target luma; a step to a bright one over-exposes at first,
    then the gain decays to the new target as exp(-t/τ) (τ = 0.4 s nominal)."""
    cam = _cam(auto_exposure="nominal")
    R = np.eye(3)
    cam.observe(0.0, R)
    out = cam.process(_planes(50))
    assert out[:72].mean() == pytest.approx(110, abs=1.5)  # settled at power-on: 50 x 2.2
    dt = 1 / 30
    means = []
    for k in range(1, 31):
        cam.observe(k * dt, R)
        means.append(float(cam.process(_planes(200))[:72].mean()))
    assert means[0] > 250  # still the dark scene's gain: over-exposed
    gain_after_1s = 0.55 + (2.2 - 0.55) * math.exp(-1.0 / 0.4)  # target 110/200
    assert means[-1] == pytest.approx(min(255, 200 * gain_after_1s), abs=2.0)
    assert means[-1] < means[10] < means[0]


def test_vignetting_darkens_the_corners_by_its_strength() -> None:
    for strength, a in (("nominal", 0.25), ("harder", 0.45)):
        out = _cam(vignetting=strength).process(_planes(200))
        assert out[36, 48] == pytest.approx(200, abs=1)
        assert out[0, 0] == pytest.approx(200 * (1 - a), abs=1.5)


def test_white_balance_is_the_drones_own_colour_response() -> None:
    """A grey scene: the drone's warm cast (U −4, V +5 nominal); the grey-world loop removes half of a
    coloured scene's mean chroma once settled."""
    cam = _cam(white_balance="nominal")
    cam.observe(0.0, np.eye(3))
    out = cam.process(_planes(120))
    u, v = out[72:].reshape(-1)[: 36 * 48], out[72:].reshape(-1)[36 * 48 :]
    assert (int(u.mean().round()), int(v.mean().round())) == (124, 133)
    tinted = _planes(120)
    tinted[72:].reshape(-1)[: 36 * 48] = 148  # a blue-ish scene: U + 20
    for k in range(1, 90):
        cam.observe(k / 30, np.eye(3))
        out = cam.process(tinted)
    u = out[72:].reshape(-1)[: 36 * 48]
    assert u.mean() == pytest.approx(128 + 0.9 * (20 - 10) - 4, abs=1.0)


def test_noise_has_its_sigma_and_is_seeded() -> None:
    a, b = _cam(noise="nominal"), _cam(noise="nominal")
    flat = _planes(120)
    fa, fb = a.process(flat), b.process(flat)
    assert np.array_equal(fa, fb)
    assert float((fa[:72].astype(np.float64) - 120).std()) == pytest.approx(1.5, rel=0.15)
    assert float((_cam(noise="harder").process(flat)[:72].astype(np.float64) - 120).std()) == pytest.approx(
        4.0, rel=0.1
    )


def _edge() -> np.ndarray:
    p = _planes(40)
    p[:72, 48:] = 220
    return p


def _edge_x(rows: np.ndarray) -> np.ndarray:
    return np.array([np.interp(130.0, r.astype(np.float64), np.arange(len(r))) for r in rows])


def test_rolling_shutter_shears_and_motion_blur_smears_a_vertical_edge_when_the_camera_yaws() -> None:
    """Yawing right at 1.5 rad/s: each row is read 20 ms/72 after the one above while the scene slides left,
    so a vertical edge leans left by f·ω·t_readout over the picture (f = 68.3 px at this size: 2.0 px).
    Yawing at 5 rad/s with the harder 20 ms exposure smears a step over a box of f·ω·t ≈ 7 px."""
    w = 1.5
    R1 = cv2.Rodrigues(np.array([0.0, w / 30, 0.0]))[0]
    cam = _cam(rolling_shutter="nominal")
    cam.observe(0.0, np.eye(3))
    cam.observe(1 / 30, R1)
    assert cam._rate[1] == pytest.approx(w)
    out = cam.process(_edge())
    x = _edge_x(out[:72, 40:56]) + 40
    lean = x[-1] - x[0]
    f = ideal_tello().scaled(0.1).fx
    assert lean == pytest.approx(-f * w * 0.020 * 71 / 72, abs=0.3)
    still = _cam(rolling_shutter="nominal").process(_edge())
    assert np.array_equal(still, _edge())  # no rate: nothing moves

    blur = _cam(motion_blur="harder")
    blur.observe(0.0, np.eye(3))
    blur.observe(1 / 30, cv2.Rodrigues(np.array([0.0, 5.0 / 30, 0.0]))[0])
    row = blur.process(_edge())[36].astype(int)
    ramp = np.flatnonzero((row > 45) & (row < 215))
    assert len(ramp) == round(f * 5.0 * 0.020) - 1  # a box of k px turns a step into k - 1 intermediate pixels
