"""Pure image and geometry helpers for the page: JPEG, depth colouring, top-down map, ellipses.

No I/O and no bus: arrays in, arrays or bytes out.
"""

from __future__ import annotations

import functools
import math
from typing import Any, Literal

import cv2
import numpy as np
import numpy.typing as npt

U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

# 95 % of a 2-D Gaussian lies inside this many standard deviations (sqrt of chi²(2) at 0.95).
SIGMA_95_2D = math.sqrt(-2.0 * math.log(0.05))


def fit_size(width: int, height: int, max_side: int) -> tuple[int, int]:
    """(w, h) scaled down so that the longest side is at most ``max_side`` (never up)."""
    if width <= 0 or height <= 0:
        raise ValueError(f"image size {width}x{height} is empty")
    s = min(1.0, max_side / max(width, height))
    return max(1, round(width * s)), max(1, round(height * s))


def downscale(img: npt.NDArray[Any], max_side: int) -> npt.NDArray[Any]:
    """Area-averaged downscale of an image so its longest side is at most ``max_side``."""
    h, w = img.shape[:2]
    nw, nh = fit_size(w, h, max_side)
    if (nw, nh) == (w, h):
        return img
    return np.asarray(cv2.resize(img, (nw, nh), interpolation=cv2.INTER_AREA))


def downscale_nearest(img: npt.NDArray[Any], max_side: int) -> npt.NDArray[Any]:
    """Nearest-neighbour downscale (any dtype OpenCV resizes) so the longest side is at most ``max_side``."""
    h, w = img.shape[:2]
    nw, nh = fit_size(w, h, max_side)
    if (nw, nh) == (w, h):
        return img
    return np.asarray(cv2.resize(img, (nw, nh), interpolation=cv2.INTER_NEAREST))


def downscale_depth(depth_m: F32, max_side: int) -> F32:
    """Nearest-neighbour downscale of a depth map (averaging would invent depths at holes and edges)."""
    return np.asarray(downscale_nearest(depth_m, max_side), dtype=np.float32)


def _check_u8(a: npt.NDArray[Any], who: str) -> None:
    if a.dtype != np.uint8 or a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] != 3):
        raise ValueError(f"{who} needs uint8 HxW or HxWx3, got {a.dtype} {a.shape}")


def jpeg_bgr(bgr: npt.NDArray[np.generic], quality: int = 75) -> bytes:
    """JPEG bytes of an H x W x 3 BGR (OpenCV's order) or H x W grey uint8 image."""
    a = np.asarray(bgr)
    _check_u8(a, "jpeg_bgr")
    ok, buf = cv2.imencode(".jpg", a, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError(f"JPEG encoding failed for an image of shape {a.shape}")
    return bytes(buf.tobytes())


def jpeg_rgb(rgb: npt.NDArray[np.generic], quality: int = 75) -> bytes:
    """JPEG bytes of an H x W x 3 RGB (or H x W grey) uint8 image."""
    a = np.asarray(rgb)
    _check_u8(a, "jpeg_rgb")
    return jpeg_bgr(cv2.cvtColor(a, cv2.COLOR_RGB2BGR) if a.ndim == 3 else a, quality)


def jpeg_scaled(
    img: npt.NDArray[np.generic], order: Literal["rgb", "bgr"], max_side: int, quality: int = 75
) -> tuple[bytes, int, int]:
    """(JPEG, width, height) of a uint8 image downscaled to ``max_side``: scaled first, then the
    channels reordered (on the smaller image), then encoded; the input is never copied whole."""
    a = np.asarray(img)
    _check_u8(a, "jpeg_scaled")
    small = downscale(a, max_side)
    if order == "rgb" and small.ndim == 3:
        small = cv2.cvtColor(small, cv2.COLOR_RGB2BGR)
    h, w = small.shape[:2]
    return jpeg_bgr(small, quality), int(w), int(h)


def decode_jpeg_bgr(data: bytes, width: int, height: int, max_side: int) -> U8:
    """BGR pixels of a JPEG (or PNG), decoded at 1/2, 1/4 or 1/8 scale by the decoder itself when even
    that is still at least ``max_side`` on its longest side (``width`` / ``height`` as the message says;
    0 = unknown: full size)."""
    buf = np.frombuffer(data, np.uint8)
    flag = cv2.IMREAD_COLOR
    longest = max(width, height)
    for factor, reduced in (
        (8, cv2.IMREAD_REDUCED_COLOR_8),
        (4, cv2.IMREAD_REDUCED_COLOR_4),
        (2, cv2.IMREAD_REDUCED_COLOR_2),
    ):
        if width > 0 and height > 0 and longest // factor >= max_side:
            flag = reduced
            break
    img = cv2.imdecode(buf, flag)
    if img is None:
        raise ValueError(f"undecodable image ({len(data)} bytes)")
    return np.asarray(img, np.uint8)


@functools.lru_cache(maxsize=8)
def depth_lut_bgr(depth_scale: float, max_m: float) -> U8:
    """65536 x 3 BGR colours of every 16UC1 depth value: the colours :func:`colorize_depth` gives
    the same depth in metres (value / ``depth_scale``), black for 0 (no measurement)."""
    if not (depth_scale > 0 and math.isfinite(depth_scale)):
        raise ValueError(f"16UC1 depth needs a positive depth_scale, got {depth_scale}")
    if max_m <= 0:
        raise ValueError(f"max_m must be positive, got {max_m}")
    d = np.arange(65536, dtype=np.float32) / np.float32(depth_scale)
    scaled = np.clip(np.rint(d * (255.0 / max_m)), 0, 255).astype(np.uint8)
    turbo = cv2.applyColorMap(np.arange(256, dtype=np.uint8).reshape(1, -1), cv2.COLORMAP_TURBO)[0]
    lut = np.ascontiguousarray(turbo[scaled])
    lut[0] = 0
    lut.setflags(write=False)
    return lut


def colorize_depth_u16_bgr(depth: npt.NDArray[np.uint16], depth_scale: float, max_m: float) -> U8:
    """BGR image of a 16UC1 depth image in one table look-up (see :func:`depth_lut_bgr`)."""
    return np.asarray(depth_lut_bgr(float(depth_scale), float(max_m))[np.asarray(depth, np.uint16)])


def depth_stats_u16(depth: npt.NDArray[np.uint16], depth_scale: float) -> tuple[float, float | None]:
    """(fraction of pixels with a measurement, median depth in metres of those or None) of a 16UC1
    image, from its histogram (exact: the same as ``np.median`` of the measured depths)."""
    d = np.asarray(depth, np.uint16)
    hist = np.bincount(d.ravel(), minlength=65536)
    n_valid = d.size - int(hist[0])
    if n_valid == 0:
        return 0.0, None
    c = np.cumsum(hist[1:])
    # The middle one (odd count) or the mean of the middle two (even count), as np.median.
    lo = int(np.searchsorted(c, (n_valid - 1) // 2 + 1)) + 1
    hi = int(np.searchsorted(c, n_valid // 2 + 1)) + 1
    median = (np.float32(lo) / np.float32(depth_scale) + np.float32(hi) / np.float32(depth_scale)) / 2
    return n_valid / max(1, d.size), float(median)


def colorize_depth(depth_m: npt.NDArray[np.floating], max_m: float) -> U8:
    """RGB image of a depth map: turbo colour map over [0, max_m]; no measurement (0, NaN) is black."""
    if max_m <= 0:
        raise ValueError(f"max_m must be positive, got {max_m}")
    d = np.asarray(depth_m, dtype=np.float32)
    valid = np.isfinite(d) & (d > 0)
    scaled = np.zeros(d.shape, np.uint8)
    scaled[valid] = np.clip(np.rint(d[valid] * (255.0 / max_m)), 0, 255).astype(np.uint8)
    bgr = cv2.applyColorMap(scaled, cv2.COLORMAP_TURBO)
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    rgb[~valid] = 0
    return np.asarray(rgb, dtype=np.uint8)


def depth_to_m(depth: npt.NDArray[np.generic], encoding: str, depth_scale: float) -> F32:
    """Depth in metres of a 16UC1 (``depth_scale`` units per metre) or 32FC1 (metres) image."""
    if encoding == "16UC1":
        if not (depth_scale > 0 and math.isfinite(depth_scale)):
            raise ValueError(f"16UC1 depth needs a positive depth_scale, got {depth_scale}")
        return (np.asarray(depth, np.float32) / np.float32(depth_scale)).astype(np.float32)
    if encoding == "32FC1":
        return np.asarray(depth, np.float32)
    raise ValueError(f"unsupported depth encoding {encoding!r} (16UC1 or 32FC1)")


def top_down(points_xyz: F32, colors_rgb: U8 | None, cell_m: float) -> tuple[F32, U8]:
    """Orthographic view from above: one point per ``cell_m`` grid cell on x-y, the highest one.

    Returns (N x 2 float32 x-y, N x 3 uint8 colours); grey when no colours were given.
    """
    pts = np.asarray(points_xyz, np.float32).reshape(-1, 3)
    if colors_rgb is None or len(colors_rgb) != len(pts):
        cols = np.full((len(pts), 3), 160, np.uint8)
    else:
        cols = np.asarray(colors_rgb, np.uint8).reshape(-1, 3)
    finite = np.isfinite(pts).all(axis=1)
    pts, cols = pts[finite], cols[finite]
    if len(pts) == 0:
        return np.zeros((0, 2), np.float32), np.zeros((0, 3), np.uint8)
    cells = np.floor(pts[:, :2] / np.float32(cell_m)).astype(np.int64)
    # Sort by cell, then by height descending, and keep the first of each cell.
    order = np.lexsort((-pts[:, 2], cells[:, 1], cells[:, 0]))
    c = cells[order]
    first = np.ones(len(c), bool)
    first[1:] = np.any(c[1:] != c[:-1], axis=1)
    keep = order[first]
    return np.ascontiguousarray(pts[keep, :2]), np.ascontiguousarray(cols[keep])


def ellipse_2d(cov_xy: npt.ArrayLike, n_sigma: float = SIGMA_95_2D) -> tuple[float, float, float]:
    """(semi-major m, semi-minor m, angle of the major axis from +x rad) of a 2x2 covariance."""
    C = np.asarray(cov_xy, np.float64).reshape(2, 2)
    if not np.isfinite(C).all():
        raise ValueError("covariance has a non-finite value")
    C = 0.5 * (C + C.T)
    vals, vecs = np.linalg.eigh(C)  # ascending
    if vals[0] < -1e-12 * max(1.0, abs(vals[1])):
        raise ValueError(f"covariance is not positive semi-definite (eigenvalues {vals.tolist()})")
    vals = np.clip(vals, 0.0, None)
    major = vecs[:, 1]
    angle = math.atan2(float(major[1]), float(major[0]))
    # An axis is a line: keep the angle in (-pi/2, pi/2].
    if angle <= -math.pi / 2:
        angle += math.pi
    elif angle > math.pi / 2:
        angle -= math.pi
    return n_sigma * math.sqrt(float(vals[1])), n_sigma * math.sqrt(float(vals[0])), angle


def scaled_intrinsics(
    width: int, height: int, fx: float, fy: float, cx: float, cy: float, target_width: int
) -> tuple[int, int, float, float, float, float]:
    """Pinhole intrinsics of the same camera at ``target_width`` pixels wide (never upscaled)."""
    s = min(1.0, target_width / width)
    w, h = max(1, round(width * s)), max(1, round(height * s))
    sx, sy = w / width, h / height
    # Pixel centres: u' + 0.5 = s (u + 0.5).
    return w, h, fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5
