"""Pure image and geometry helpers for the page: JPEG, depth colouring, top-down map, ellipses.

No I/O and no bus: arrays in, arrays or bytes out. Pillow encodes and decodes (its libjpeg-turbo writes
the same JPEG bytes OpenCV's does at the same quality, and decodes the same pixels, reduced or not);
scaling and the turbo colour map are NumPy's. No OpenCV: the dashboard's image holds none.
"""

from __future__ import annotations

import functools
import io
import math
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from PIL import Image, UnidentifiedImageError

U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

# 95 % of a 2-D Gaussian lies inside this many standard deviations (sqrt of chi²(2) at 0.95).
SIGMA_95_2D = math.sqrt(-2.0 * math.log(0.05))

# The turbo colour map (Google's, as OpenCV's COLORMAP_TURBO gives it): 256 RGB colours, index 0 dark blue
# to 255 dark red; the dashboard's tests compare it with OpenCV's where OpenCV is installed.
TURBO_RGB: U8 = np.frombuffer(
    bytes.fromhex(
        "30123b32154333184a341b51351e5836215f37246638276d392a733a2d793b2f803c32863d358b3e38913f3b973f3e9c"
        "4040a24143a74146ac4249b1424bb5434eba4451bf4454c34456c74559cb455ccf455ed34661d64664da4666dd4669e0"
        "466be3476ee64771e94773eb4776ee4778f0477bf2467df44680f64682f84685fa4687fb458afc458cfd448ffe4391fe"
        "4294ff4196ff4099ff3e9bfe3d9efe3ba0fd3aa3fc38a5fb37a8fa35abf833adf731aff52fb2f42eb4f22cb7f02ab9ee"
        "28bceb27bee925c0e723c3e422c5e220c7df1fc9dd1ecbda1ccdd81bd0d51ad2d21ad4d019d5cd18d7ca18d9c818dbc5"
        "18ddc218dec018e0bd19e2bb19e3b91ae4b61ce6b41de7b21fe9af20eaac22ebaa25eca727eea42aefa12cf09e2ff19b"
        "32f29835f39438f4913cf58e3ff68a43f78746f8844af8804ef97d52fa7a55fa7659fb735dfc6f61fc6c65fd6969fd66"
        "6dfe6271fe5f75fe5c79fe597dff5680ff5384ff5188ff4e8bff4b8fff4992ff4796fe4499fe429cfe409ffd3fa1fd3d"
        "a4fc3ca7fc3aa9fb39acfb38affa37b1f936b4f836b7f735b9f635bcf534bef434c1f334c3f134c6f034c8ef34cbed34"
        "cdec34d0ea34d2e935d4e735d7e535d9e436dbe236dde037dfdf37e1dd37e3db38e5d938e7d739e9d539ebd339ecd13a"
        "eecf3aefcd3af1cb3af2c93af4c73af5c53af6c33af7c13af8be39f9bc39faba39fbb838fbb637fcb336fcb136fdae35"
        "fdac34fea933fea732fea431fea130fe9e2ffe9b2dfe992cfe962bfe932afe9029fd8d27fd8a26fc8725fc8423fb8122"
        "fb7e21fa7b1ff9781ef9751df8721cf76f1af66c19f56918f46617f36315f26014f15d13f05b12ef5811ed5510ec530f"
        "eb500eea4e0de84b0ce7490ce5470be4450ae2430ae14109df3f08dd3d08dc3b07da3907d83706d63506d43305d23105"
        "d02f05ce2d04cc2b04ca2a04c82803c52603c32503c12302be2102bc2002b91e02b71d02b41b01b21a01af1801ac1701"
        "a91601a71401a41301a112019e10019b0f01980e01950d01920b018e0a018b09028808028507028106027e05027a0403"
    ),
    np.uint8,
).reshape(256, 3)


def fit_size(width: int, height: int, max_side: int) -> tuple[int, int]:
    """(w, h) scaled down so that the longest side is at most ``max_side`` (never up)."""
    if width <= 0 or height <= 0:
        raise ValueError(f"image size {width}x{height} is empty")
    s = min(1.0, max_side / max(width, height))
    return max(1, round(width * s)), max(1, round(height * s))


@functools.lru_cache(maxsize=32)
def _area_taps(n_in: int, n_out: int) -> tuple[npt.NDArray[np.intp], F32]:
    """For each of ``n_out`` pixels of a downscale from ``n_in``: the input pixels its footprint covers
    (n_out x k indices) and the fraction of the footprint each covers (weights summing to 1)."""
    s = n_in / n_out
    start = np.arange(n_out, dtype=np.float64) * s
    first = np.floor(start).astype(np.intp)
    idx = first[:, None] + np.arange(math.ceil(s) + 1, dtype=np.intp)
    covered = np.minimum(idx + 1, (start + s)[:, None]) - np.maximum(idx, start[:, None])
    w = np.clip(covered, 0.0, None) / s
    idx = np.minimum(idx, n_in - 1)  # a tap past the edge covers nothing (weight 0)
    idx.setflags(write=False)
    return idx, w.astype(np.float32)


def _area_axis(a: npt.NDArray[Any], n_out: int, axis: int) -> F32:
    idx, w = _area_taps(a.shape[axis], n_out)
    shape = [1] * a.ndim
    shape[axis] = n_out
    out: F32 = np.take(a, idx[:, 0], axis=axis) * w[:, 0].reshape(shape)
    for j in range(1, idx.shape[1]):
        out += np.take(a, idx[:, j], axis=axis) * w[:, j].reshape(shape)
    return out


def downscale(img: npt.NDArray[Any], max_side: int) -> npt.NDArray[Any]:
    """Area-averaged downscale of an image so its longest side is at most ``max_side``: each output pixel
    the mean of the input it covers, fractions of pixels weighted by their coverage (OpenCV's INTER_AREA)."""
    h, w = img.shape[:2]
    nw, nh = fit_size(w, h, max_side)
    if (nw, nh) == (w, h):
        return img
    a = np.asarray(img)
    if h % nh == 0 and w % nw == 0 and h // nh == w // nw and np.issubdtype(a.dtype, np.integer):
        # a whole factor: block sums, rounded half up ((sum + n/2) // n, as OpenCV's fast path)
        n = (h // nh) ** 2
        sums: npt.NDArray[np.int64] = a.reshape(nh, h // nh, nw, w // nw, *a.shape[2:]).sum(axis=(1, 3), dtype=np.int64)
        return np.asarray((sums + n // 2) // n, dtype=a.dtype)
    # along y (whole rows), then along x on the fewer rows: the taps of one output pixel at a time
    out = _area_axis(_area_axis(a, nh, 0), nw, 1)
    if np.issubdtype(a.dtype, np.integer):
        info = np.iinfo(a.dtype)
        return np.clip(np.rint(out), info.min, info.max).astype(a.dtype)
    return out.astype(a.dtype)


def downscale_nearest(img: npt.NDArray[Any], max_side: int) -> npt.NDArray[Any]:
    """Nearest-neighbour downscale (any dtype) so the longest side is at most ``max_side``: output pixel
    (x, y) is input pixel (floor(x * w / nw), floor(y * h / nh)), as OpenCV's INTER_NEAREST picks."""
    h, w = img.shape[:2]
    nw, nh = fit_size(w, h, max_side)
    if (nw, nh) == (w, h):
        return img
    xs = np.minimum(np.floor(np.arange(nw) * (1.0 / (nw / w))).astype(np.intp), w - 1)
    ys = np.minimum(np.floor(np.arange(nh) * (1.0 / (nh / h))).astype(np.intp), h - 1)
    return np.ascontiguousarray(np.asarray(img)[ys[:, None], xs])


def downscale_depth(depth_m: F32, max_side: int) -> F32:
    """Nearest-neighbour downscale of a depth map (averaging would invent depths at holes and edges)."""
    return np.asarray(downscale_nearest(depth_m, max_side), dtype=np.float32)


def _check_u8(a: npt.NDArray[Any], who: str) -> None:
    if a.dtype != np.uint8 or a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] != 3):
        raise ValueError(f"{who} needs uint8 HxW or HxWx3, got {a.dtype} {a.shape}")


def _jpeg(rgb: U8, quality: int) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb)).save(buf, format="JPEG", quality=int(quality))
    return buf.getvalue()


def jpeg_bgr(bgr: npt.NDArray[np.generic], quality: int = 75) -> bytes:
    """JPEG bytes of an H x W x 3 BGR or H x W grey uint8 image."""
    a = np.asarray(bgr)
    _check_u8(a, "jpeg_bgr")
    return _jpeg(a[..., ::-1] if a.ndim == 3 else a, quality)


def jpeg_rgb(rgb: npt.NDArray[np.generic], quality: int = 75) -> bytes:
    """JPEG bytes of an H x W x 3 RGB (or H x W grey) uint8 image."""
    a = np.asarray(rgb)
    _check_u8(a, "jpeg_rgb")
    return _jpeg(a, quality)


def jpeg_scaled(
    img: npt.NDArray[np.generic], order: Literal["rgb", "bgr"], max_side: int, quality: int = 75
) -> tuple[bytes, int, int]:
    """(JPEG, width, height) of a uint8 image downscaled to ``max_side``: scaled first, then the
    channels reordered (on the smaller image), then encoded; the input is never copied whole."""
    a = np.asarray(img)
    _check_u8(a, "jpeg_scaled")
    small = downscale(a, max_side)
    if order == "bgr" and small.ndim == 3:
        small = small[..., ::-1]
    h, w = small.shape[:2]
    return _jpeg(small, quality), int(w), int(h)


def _open(data: bytes, formats: tuple[str, ...]) -> Image.Image:
    try:
        return Image.open(io.BytesIO(data), formats=formats)
    except (UnidentifiedImageError, OSError, Image.DecompressionBombError, SyntaxError, ValueError) as exc:
        raise ValueError(f"undecodable image ({len(data)} bytes): {exc}") from exc


def decode_jpeg_rgb(data: bytes, width: int, height: int, max_side: int) -> U8:
    """RGB pixels of a JPEG (or PNG), a JPEG decoded at 1/2, 1/4 or 1/8 scale by the decoder itself when
    even that is still at least ``max_side`` on its longest side (``width`` / ``height`` as the message
    says; 0 = unknown: full size). Grey becomes three equal channels."""
    im = _open(data, ("JPEG", "PNG"))
    longest = max(width, height)
    try:
        for factor in (8, 4, 2):
            if width > 0 and height > 0 and longest // factor >= max_side:
                im.draft("RGB", (im.width // factor, im.height // factor))  # JPEG only: DCT scaling
                break
        return np.asarray(im.convert("RGB"), np.uint8)
    except (OSError, Image.DecompressionBombError, SyntaxError, ValueError) as exc:
        raise ValueError(f"undecodable image ({len(data)} bytes): {exc}") from exc


def decode_png(data: bytes) -> npt.NDArray[np.generic]:
    """The pixels of a PNG as stored: H x W uint16 (16-bit grey, depth), H x W uint8 (grey) or
    H x W x 3 uint8 RGB (anything else, converted)."""
    im = _open(data, ("PNG",))
    try:
        if im.mode in ("I;16", "I;16B", "I;16L"):
            return np.asarray(im, np.uint16)
        if im.mode == "I":  # 16-bit grey as some Pillow versions open it
            return np.asarray(im).astype(np.uint16)
        return np.asarray(im if im.mode == "L" else im.convert("RGB"), np.uint8)
    except (OSError, Image.DecompressionBombError, SyntaxError, ValueError) as exc:
        raise ValueError(f"undecodable image ({len(data)} bytes): {exc}") from exc


@functools.lru_cache(maxsize=8)
def depth_lut_rgb(depth_scale: float, max_m: float) -> U8:
    """65536 x 3 RGB colours of every 16UC1 depth value: the colours :func:`colorize_depth` gives
    the same depth in metres (value / ``depth_scale``), black for 0 (no measurement)."""
    if not (depth_scale > 0 and math.isfinite(depth_scale)):
        raise ValueError(f"16UC1 depth needs a positive depth_scale, got {depth_scale}")
    if max_m <= 0:
        raise ValueError(f"max_m must be positive, got {max_m}")
    d = np.arange(65536, dtype=np.float32) / np.float32(depth_scale)
    scaled = np.clip(np.rint(d * (255.0 / max_m)), 0, 255).astype(np.uint8)
    lut = np.ascontiguousarray(TURBO_RGB[scaled])
    lut[0] = 0
    lut.setflags(write=False)
    return lut


def colorize_depth_u16_rgb(depth: npt.NDArray[np.uint16], depth_scale: float, max_m: float) -> U8:
    """RGB image of a 16UC1 depth image in one table look-up (see :func:`depth_lut_rgb`)."""
    return np.asarray(depth_lut_rgb(float(depth_scale), float(max_m))[np.asarray(depth, np.uint16)])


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
    rgb = TURBO_RGB[scaled]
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
