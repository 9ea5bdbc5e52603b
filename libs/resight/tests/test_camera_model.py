"""Camera models in the camera_info layout, undistortion, and the calibration command's pieces."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from resight import calibration, geometry
from resight.camera_model import (
    CameraFileError,
    CameraModel,
    Undistorter,
    camera_info_yaml,
    distortion_of,
    is_distorted,
    parse_camera_info,
    read_camera_info,
    write_camera_info,
)

LENS = CameraModel(960, 720, 921.17, 919.02, 459.9, 351.24, (-0.0335, 0.105, 0.00126, -0.00665, 0.0), "tello")


def test_camera_info_round_trip_in_the_ros_layout(tmp_path: Path) -> None:
    p = tmp_path / "cam.yaml"
    write_camera_info(LENS, p)
    doc = yaml.safe_load(p.read_text())
    assert set(doc) == {
        "image_width",
        "image_height",
        "camera_name",
        "camera_matrix",
        "distortion_model",
        "distortion_coefficients",
        "rectification_matrix",
        "projection_matrix",
    }
    assert doc["camera_matrix"] == {"rows": 3, "cols": 3, "data": pytest.approx(LENS.K.reshape(-1).tolist())}
    assert doc["distortion_model"] == "plumb_bob" and doc["projection_matrix"]["cols"] == 4
    assert read_camera_info(p) == LENS


def test_bad_camera_files_name_the_field(tmp_path: Path) -> None:
    good = yaml.safe_load(camera_info_yaml(LENS))
    cases = [
        ({"image_width": -3}, "image_width: expected a positive integer"),
        ({"camera_matrix": {"rows": 3, "cols": 3, "data": [1, 2]}}, "camera_matrix: expected 3x3"),
        ({"camera_matrix": {"rows": 3, "cols": 3, "data": [900, 0, 480, 0, 900, 360, 0, 1, 1]}}, "camera_matrix"),
        ({"distortion_model": "equidistant"}, "equidistant"),
        ({"distortion_coefficients": {"rows": 1, "cols": 3, "data": [0.1, 0.2, 0.3]}}, "4 or 5 numbers"),
    ]
    for change, msg in cases:
        with pytest.raises(CameraFileError, match=msg):
            parse_camera_info(yaml.safe_dump({**good, **change}), "cam.yaml")
    with pytest.raises(CameraFileError, match="nope.yaml: cannot read"):
        read_camera_info(tmp_path / "nope.yaml")


def test_intrinsics_message_carries_the_lens_at_any_scale() -> None:
    intr = LENS.intrinsics()
    assert intr.distortion_model == "plumb_bob" and list(intr.distortion) == list(LENS.distortion)
    half = geometry.scaled_intrinsics(intr, 0.5)
    assert (half.width, half.fx, list(half.distortion)) == (480, LENS.fx / 2, list(LENS.distortion))
    assert is_distorted(half) and not is_distorted(LENS.pinhole_intrinsics())
    assert CameraModel.from_intrinsics(half, "tello") == LENS.scaled(0.5)
    assert distortion_of(LENS.pinhole_intrinsics()) == (0.0,) * 5


def test_undistorted_points_and_image_are_the_pinholes() -> None:
    """A 3-D point projected through the lens, undistorted, lands where the pinhole projects it; the
    undistorted image of a rendered-through-the-lens dot pattern has its dots at the pinhole's pixels."""
    rng = np.random.default_rng(0)
    P = np.stack([rng.uniform(-0.45, 0.45, 50), rng.uniform(-0.35, 0.35, 50), np.ones(50)], 1)
    pin = CameraModel(960, 720, LENS.fx, LENS.fy, LENS.cx, LENS.cy)
    u = Undistorter(LENS.intrinsics())
    assert np.abs(u.points(LENS.project(P)) - pin.project(P)).max() < 1e-3
    assert u.pinhole == LENS.pinhole_intrinsics()
    # an image: a bright square at a pinhole position, drawn where the lens puts it
    img = np.zeros((720, 960), np.uint8)
    X = np.array([[0.4, 0.3, 1.0]])
    ud, vd = LENS.project(X)[0]
    cv2.circle(img, (round(ud * 8), round(vd * 8)), 4 * 8, 255, -1, shift=3)
    out = u.image(img)
    m = cv2.moments(out)
    up, vp = pin.project(X)[0]
    assert (m["m10"] / m["m00"], m["m01"] / m["m00"]) == pytest.approx((up, vp), abs=0.25)
    assert abs(ud - up) > 3  # the lens did move it


def test_board_specs() -> None:
    b = calibration.parse_board("chessboard:9x6:0.025")
    assert (b.kind, b.cols, b.rows, b.square_m) == ("chessboard", 9, 6, 0.025)
    assert b.object_points()[10].tolist() == pytest.approx([0.025, 0.025, 0.0])
    c = calibration.parse_board("charuco:5x7:0.04:0.03")
    assert (c.kind, c.dictionary) == ("charuco", "DICT_5X5_100")
    for bad, msg in (("chess:9x6", "expected"), ("charuco:5x7:0.04:0.05", "marker"), ("chessboard:1x6:0.02", "2 x 2")):
        with pytest.raises(calibration.CalibrationError, match=msg):
            calibration.parse_board(bad)


def test_charuco_corners_are_found_on_a_printed_board() -> None:
    b = calibration.parse_board("charuco:5x7:0.04:0.03")
    cb, _ = calibration._charuco(b)
    sheet = np.asarray(cb.generateImage((500, 700), marginSize=20), np.uint8)
    views = calibration.Views()
    assert calibration.add_view(views, "sheet", sheet, b)
    assert len(views.image_points[0]) == (5 - 1) * (7 - 1)  # every inner corner
    assert not calibration.add_view(views, "blank", np.full((700, 500), 255, np.uint8), b)
    with pytest.raises(calibration.CalibrationError, match="calibration needs at least 3"):
        calibration.calibrate(views)
