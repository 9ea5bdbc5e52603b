"""Pure image and geometry helpers for the page: JPEG, depth colouring, top-down map, ellipses.

No I/O and no bus: arrays in, arrays or bytes out.
"""

from __future__ import annotations

import math
from typing import Any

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


def downscale_depth(depth_m: F32, max_side: int) -> F32:
    """Nearest-neighbour downscale of a depth map (averaging would invent depths at holes and edges)."""
    h, w = depth_m.shape[:2]
    nw, nh = fit_size(w, h, max_side)
    if (nw, nh) == (w, h):
        return depth_m
    return np.asarray(cv2.resize(depth_m, (nw, nh), interpolation=cv2.INTER_NEAREST), dtype=np.float32)


def jpeg_rgb(rgb: npt.NDArray[np.generic], quality: int = 75) -> bytes:
    """JPEG bytes of an H x W x 3 RGB (or H x W grey) uint8 image."""
    a = np.asarray(rgb)
    if a.dtype != np.uint8 or a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] != 3):
        raise ValueError(f"jpeg_rgb needs uint8 HxW or HxWx3, got {a.dtype} {a.shape}")
    bgr = cv2.cvtColor(a, cv2.COLOR_RGB2BGR) if a.ndim == 3 else a
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError(f"JPEG encoding failed for an image of shape {a.shape}")
    return bytes(buf.tobytes())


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
