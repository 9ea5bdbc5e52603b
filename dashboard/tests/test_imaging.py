"""The pure helpers, against closed forms or a second computation."""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt
import pytest
from resight_dashboard import imaging


def test_colorize_depth_matches_turbo_lut_and_blacks_out_holes() -> None:
    depth = np.array([[0.0, 1.5, 3.0], [np.nan, 6.0, 60.0]], np.float32)
    rgb = imaging.colorize_depth(depth, max_m=6.0)
    lut = cv2.cvtColor(
        cv2.applyColorMap(np.arange(256, dtype=np.uint8).reshape(1, -1), cv2.COLORMAP_TURBO),
        cv2.COLOR_BGR2RGB,
    )[0]
    assert rgb[0, 0].tolist() == [0, 0, 0]  # no measurement
    assert rgb[1, 0].tolist() == [0, 0, 0]  # NaN
    assert rgb[0, 1].tolist() == lut[round(1.5 / 6.0 * 255)].tolist()
    assert rgb[0, 2].tolist() == lut[round(3.0 / 6.0 * 255)].tolist()
    assert rgb[1, 1].tolist() == lut[255].tolist()  # at the range end
    assert rgb[1, 2].tolist() == lut[255].tolist()  # beyond it saturates


def test_depth_to_m_scales_16uc1_and_refuses_bad_scale() -> None:
    d = np.array([[0, 1000, 2500]], np.uint16)
    assert imaging.depth_to_m(d, "16UC1", 1000.0).tolist() == [[0.0, 1.0, 2.5]]
    assert imaging.depth_to_m(d, "16UC1", 5000.0)[0, 2] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="depth_scale"):
        imaging.depth_to_m(d, "16UC1", 0.0)
    with pytest.raises(ValueError, match="unsupported depth encoding"):
        imaging.depth_to_m(d, "mono8", 1000.0)


def test_jpeg_round_trip_keeps_colours() -> None:
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[:, :32] = (220, 30, 40)
    rgb[:, 32:] = (20, 200, 90)
    back = cv2.cvtColor(
        cv2.imdecode(np.frombuffer(imaging.jpeg_rgb(rgb, 90), np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB
    )
    assert back.shape == rgb.shape
    assert np.abs(back[:, 4:28].astype(int) - (220, 30, 40)).mean() < 6
    assert np.abs(back[:, 36:60].astype(int) - (20, 200, 90)).mean() < 6
    with pytest.raises(ValueError, match="uint8"):
        imaging.jpeg_rgb(np.zeros((4, 4, 3), np.float32))


def test_fit_size_and_downscale_never_upscale() -> None:
    assert imaging.fit_size(960, 720, 640) == (640, 480)
    assert imaging.fit_size(320, 240, 640) == (320, 240)
    assert imaging.downscale(np.zeros((720, 960, 3), np.uint8), 480).shape == (360, 480, 3)
    with pytest.raises(ValueError):
        imaging.fit_size(0, 10, 64)


def test_top_down_keeps_the_highest_point_of_each_cell() -> None:
    rng = np.random.default_rng(7)
    pts = np.array(
        [
            [0.01, 0.01, 0.2],
            [0.02, 0.015, 1.4],
            [0.005, 0.02, 0.9],  # one 5 cm cell: z = 1.4 wins
            [0.51, 0.51, 0.1],  # another cell
            [np.nan, 0.0, 0.0],  # dropped
        ],
        np.float32,
    )
    cols = np.array([[1, 1, 1], [2, 2, 2], [3, 3, 3], [4, 4, 4], [5, 5, 5]], np.uint8)
    xy, rgb = imaging.top_down(pts, cols, cell_m=0.05)
    got = sorted(zip(map(tuple, np.round(xy.astype(np.float64), 3).tolist()), rgb[:, 0].tolist(), strict=True))
    assert got == [((0.02, 0.015), 2), ((0.51, 0.51), 4)]
    # Random cloud: one output per occupied cell, and each is the max-z point of its cell.
    cloud = rng.uniform(-1, 1, (5000, 3)).astype(np.float32)
    xy2, _ = imaging.top_down(cloud, None, cell_m=0.25)
    cells = {tuple(c) for c in np.floor(cloud[:, :2] / np.float32(0.25)).astype(int).tolist()}
    assert len(xy2) == len(cells)
    for x, y in xy2[:50]:
        c = np.floor(np.array([x, y], np.float32) / np.float32(0.25)).astype(int)
        same = np.all(np.floor(cloud[:, :2] / np.float32(0.25)).astype(int) == c, axis=1)
        best = cloud[same][np.argmax(cloud[same, 2])]
        assert (best[0], best[1]) == (x, y)


def test_ellipse_of_a_rotated_covariance() -> None:
    a, b, theta = 0.30, 0.10, math.radians(30)
    R = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    C = R @ np.diag([a**2, b**2]) @ R.T
    major, minor, ang = imaging.ellipse_2d(C, n_sigma=1.0)
    assert major == pytest.approx(a, rel=1e-9)
    assert minor == pytest.approx(b, rel=1e-9)
    assert ang == pytest.approx(theta, abs=1e-9)
    # 95 % scale: sqrt(chi2_2(0.95)) = 2.4477
    assert imaging.ellipse_2d(C)[0] == pytest.approx(a * 2.4477, rel=1e-4)
    # The major axis of a -60 degree ellipse is reported in (-90, 90].
    R2 = np.array([[math.cos(-1.047), -math.sin(-1.047)], [math.sin(-1.047), math.cos(-1.047)]])
    assert imaging.ellipse_2d(R2 @ np.diag([4.0, 1.0]) @ R2.T)[2] == pytest.approx(-1.047, abs=1e-9)
    with pytest.raises(ValueError, match="positive semi-definite"):
        imaging.ellipse_2d([[1.0, 0.0], [0.0, -1.0]])


def test_scaled_intrinsics_half_size() -> None:
    w, h, fx, fy, cx, cy = imaging.scaled_intrinsics(960, 720, 920.0, 921.0, 479.5, 359.5, 480)
    assert (w, h) == (480, 360)
    assert (fx, fy) == (460.0, 460.5)
    # The image centre stays the image centre.
    assert (cx, cy) == (239.5, 179.5)
    assert imaging.scaled_intrinsics(320, 240, 300, 300, 160, 120, 480)[:2] == (320, 240)


@pytest.mark.parametrize(("scale", "max_m"), [(1000.0, 6.0), (5000.0, 4.0), (1.0, 100.0)])
def test_16uc1_colour_table_equals_colorize_depth_of_the_metres(scale: float, max_m: float) -> None:
    rng = np.random.default_rng(11)
    depth = rng.integers(0, 65536, (37, 53), dtype=np.uint16)
    depth[::5] = 0  # holes
    depth[0, :3] = (1, 65535, round(max_m * scale))
    lut_rgb = imaging.colorize_depth_u16_rgb(depth, scale, max_m)
    rgb = imaging.colorize_depth(imaging.depth_to_m(depth, "16UC1", scale), max_m)
    assert lut_rgb.shape == (37, 53, 3) and lut_rgb.dtype == np.uint8
    assert np.array_equal(lut_rgb, rgb)
    assert (lut_rgb[5::5] == 0).all()


def test_16uc1_stats_equal_the_median_and_ratio_of_the_measured_metres() -> None:
    rng = np.random.default_rng(12)
    for n_holes, shape in ((0, (9, 7)), (17, (8, 8)), (30, (5, 6))):  # odd, even and no valid pixel count
        depth = rng.integers(1, 9000, shape, dtype=np.uint16)
        depth.ravel()[rng.choice(depth.size, n_holes, replace=False)] = 0
        ratio, median = imaging.depth_stats_u16(depth, 1000.0)
        m = imaging.depth_to_m(depth, "16UC1", 1000.0)
        valid = m[m > 0]
        assert ratio == pytest.approx(valid.size / depth.size)
        if valid.size:
            assert median == pytest.approx(float(np.median(valid)), abs=1e-6)
        else:
            assert median is None


def test_jpeg_scaled_scales_then_reorders_and_decode_reduces_only_down_to_the_target() -> None:
    rgb = np.zeros((720, 960, 3), np.uint8)
    rgb[:, :480] = (230, 20, 20)  # red left
    rgb[:, 480:] = (20, 20, 230)  # blue right
    for img, order in ((rgb, "rgb"), (np.ascontiguousarray(rgb[..., ::-1]), "bgr")):
        jpeg, w, h = imaging.jpeg_scaled(img, order, 640, 90)  # type: ignore[arg-type]
        back = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)  # BGR
        assert (w, h) == (640, 480) and back.shape == (480, 640, 3)
        assert back[:, :300, 2].mean() > 200 and back[:, :300, 0].mean() < 50  # red left
        assert back[:, 340:, 0].mean() > 200 and back[:, 340:, 2].mean() < 50  # blue right
    big = imaging.jpeg_rgb(rgb, 90)
    assert imaging.decode_jpeg_rgb(big, 960, 720, 640).shape == (720, 960, 3)  # 1/2 would be below 640
    assert imaging.decode_jpeg_rgb(big, 960, 720, 480).shape == (360, 480, 3)  # 1/2 is exactly enough
    assert imaging.decode_jpeg_rgb(big, 960, 720, 200).shape == (180, 240, 3)  # 1/4 (1/8 would be 120)
    assert imaging.decode_jpeg_rgb(big, 960, 720, 100).shape == (90, 120, 3)  # 1/8
    assert imaging.decode_jpeg_rgb(big, 0, 0, 100).shape == (720, 960, 3)  # size unknown: full
    left = imaging.decode_jpeg_rgb(big, 960, 720, 100)[:, :50].reshape(-1, 3).mean(axis=0)
    assert left[0] > 200 and left[2] < 50  # red stays red: RGB order
    with pytest.raises(ValueError, match="undecodable"):
        imaging.decode_jpeg_rgb(b"not a jpeg", 960, 720, 640)
    with pytest.raises(ValueError, match="undecodable"):
        imaging.decode_jpeg_rgb(big[: len(big) // 2], 960, 720, 640)  # cut short
    with pytest.raises(ValueError, match="undecodable"):
        imaging.decode_png(big)  # a JPEG is not a PNG


# --- the same results as OpenCV, which the dashboard used before (its image now holds no OpenCV) ---------


def _photo(rng: np.random.Generator, h: int, w: int) -> npt.NDArray[np.uint8]:
    """Smooth gradients, a hard edge and noise: what a camera frame has."""
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.stack([xx * 255 / w, yy * 255 / h, np.where(xx > w // 3, 200, 30)], axis=-1)
    return np.clip(img + rng.normal(0, 12, img.shape), 0, 255).astype(np.uint8)


def test_turbo_table_is_opencvs() -> None:
    ref = cv2.applyColorMap(np.arange(256, dtype=np.uint8).reshape(1, -1), cv2.COLORMAP_TURBO)[0]
    assert np.array_equal(imaging.TURBO_RGB, ref[:, ::-1])
    assert imaging.TURBO_RGB[0].tolist() == [48, 18, 59] and imaging.TURBO_RGB[255].tolist() == [122, 4, 3]


@pytest.mark.parametrize(
    ("w", "h", "max_side"), [(960, 720, 640), (960, 720, 480), (848, 480, 640), (1280, 720, 640), (101, 77, 64)]
)
def test_downscales_equal_opencvs_area_and_nearest(w: int, h: int, max_side: int) -> None:
    rng = np.random.default_rng(w * h)
    for img in (_photo(rng, h, w), rng.integers(0, 256, (h, w), dtype=np.uint8)):
        got = imaging.downscale(img, max_side)
        ref = cv2.resize(img, got.shape[1::-1], interpolation=cv2.INTER_AREA)
        diff = np.abs(got.astype(int) - ref)
        assert got.dtype == np.uint8 and diff.max() <= 1 and diff.mean() < 0.01, (diff.max(), diff.mean())
    for depth in (rng.integers(0, 65536, (h, w), dtype=np.uint16), rng.uniform(0, 9, (h, w)).astype(np.float32)):
        got = imaging.downscale_nearest(depth, max_side)
        ref = cv2.resize(depth, got.shape[1::-1], interpolation=cv2.INTER_NEAREST)
        assert got.dtype == depth.dtype and np.array_equal(got, ref)


def test_jpeg_bytes_and_decoded_pixels_equal_opencvs() -> None:
    rng = np.random.default_rng(3)
    rgb = _photo(rng, 720, 960)
    for quality in (75, 90):
        ok, ref = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, quality])
        assert ok and imaging.jpeg_rgb(rgb, quality) == ref.tobytes()
        assert imaging.jpeg_bgr(np.ascontiguousarray(rgb[..., ::-1]), quality) == ref.tobytes()
    data = imaging.jpeg_rgb(rgb, 80)
    buf = np.frombuffer(data, np.uint8)
    for max_side, flag in (
        (960, cv2.IMREAD_COLOR),
        (480, cv2.IMREAD_REDUCED_COLOR_2),
        (200, cv2.IMREAD_REDUCED_COLOR_4),
        (100, cv2.IMREAD_REDUCED_COLOR_8),
    ):
        ref_rgb = cv2.imdecode(buf, flag)[..., ::-1]
        assert np.array_equal(imaging.decode_jpeg_rgb(data, 960, 720, max_side), ref_rgb), max_side
    grey = rgb[..., 1].copy()
    back = imaging.decode_jpeg_rgb(imaging.jpeg_rgb(grey, 90), 960, 720, 960)
    assert back.shape == (720, 960, 3) and np.array_equal(back[..., 0], back[..., 2])


def test_png_depth_decodes_as_opencv_wrote_it() -> None:
    rng = np.random.default_rng(4)
    depth = rng.integers(0, 65536, (240, 320), dtype=np.uint16)
    ok, png = cv2.imencode(".png", depth, [cv2.IMWRITE_PNG_COMPRESSION, 1])  # as rover_sensing's preview
    got = imaging.decode_png(png.tobytes())
    assert ok and got.dtype == np.uint16 and np.array_equal(got, depth)
    ok, png8 = cv2.imencode(".png", depth.astype(np.uint8))
    assert np.array_equal(imaging.decode_png(png8.tobytes()), depth.astype(np.uint8))
