"""numba kernels of the truth renderer: texture lookup + shading, and ray / box culling.

Single-threaded on purpose: Open3D already spreads ray casting over the cores, and a second
thread pool (numba's OpenMP layer) spin-waits between calls and doubles the CPU bill.
"""

from __future__ import annotations

import numba
import numpy as np
import numpy.typing as npt

F32 = npt.NDArray[np.float32]


@numba.njit(cache=True, nogil=True)
def colorize(
    t: F32,
    pid: npt.NDArray[np.int64],
    uv: F32,
    affine: F32,
    tex_w: npt.NDArray[np.int64],
    tex_h: npt.NDArray[np.int64],
    tex_off: npt.NDArray[np.int64],
    texels: npt.NDArray[np.uint8],
    shade: F32,
    rgb: npt.NDArray[np.uint8],
    depth: F32,
) -> None:  # pragma: no cover - compiled
    """rgb[i] = texel of the hit through barycentric (u, v), times the triangle's shade; depth[i] = t."""
    n = t.shape[0]
    for i in range(n):
        p = pid[i]
        if p < 0 or not np.isfinite(t[i]):
            rgb[i, 0] = 0
            rgb[i, 1] = 0
            rgb[i, 2] = 0
            depth[i] = 0.0
            continue
        u = uv[i, 0]
        v = uv[i, 1]
        x = int(affine[p, 0] + u * affine[p, 2] + v * affine[p, 4])
        y = int(affine[p, 1] + u * affine[p, 3] + v * affine[p, 5])
        w = tex_w[p]
        h = tex_h[p]
        x = min(max(x, 0), w - 1)
        y = min(max(y, 0), h - 1)
        k = tex_off[p] + y * w + x
        s = shade[p]
        rgb[i, 0] = min(255, int(texels[k, 0] * s))
        rgb[i, 1] = min(255, int(texels[k, 1] * s))
        rgb[i, 2] = min(255, int(texels[k, 2] * s))
        depth[i] = t[i]


@numba.njit(cache=True, nogil=True)
def rays_hitting_box(
    o: F32, d: F32, R: F32, tb: F32, lo: F32, hi: F32, t_max: F32, out: npt.NDArray[np.bool_]
) -> None:  # pragma: no cover - compiled
    """out[i] = ray i, expressed in the body frame (R, tb = body pose), enters the body's AABB
    [lo, hi] before distance t_max[i]."""
    n = o.shape[0]
    for i in range(n):
        t0 = 0.0
        t1 = t_max[i]
        ok = True
        for a in range(3):
            # body-frame origin and direction along axis a: R^T (o - tb), R^T d
            oa = (o[i, 0] - tb[0]) * R[0, a] + (o[i, 1] - tb[1]) * R[1, a] + (o[i, 2] - tb[2]) * R[2, a]
            da = d[i, 0] * R[0, a] + d[i, 1] * R[1, a] + d[i, 2] * R[2, a]
            if abs(da) < 1e-12:
                if oa < lo[a] or oa > hi[a]:
                    ok = False
                    break
                continue
            ta = (lo[a] - oa) / da
            tc = (hi[a] - oa) / da
            if ta > tc:
                ta, tc = tc, ta
            t0 = max(t0, ta)
            t1 = min(t1, tc)
            if t0 > t1:
                ok = False
                break
        out[i] = ok and t1 > 1e-4


@numba.njit(cache=True, nogil=True)
def make_rays(
    dirs_cam: F32, R: npt.NDArray[np.float64], t: npt.NDArray[np.float64], out: F32
) -> None:  # pragma: no cover - compiled
    """out[i] = (t, R @ dirs_cam[i]) — world rays of a camera at (R, t); no BLAS thread pool."""
    n = dirs_cam.shape[0]
    for i in range(n):
        x, y, z = dirs_cam[i, 0], dirs_cam[i, 1], dirs_cam[i, 2]
        out[i, 0] = t[0]
        out[i, 1] = t[1]
        out[i, 2] = t[2]
        out[i, 3] = R[0, 0] * x + R[0, 1] * y + R[0, 2] * z
        out[i, 4] = R[1, 0] * x + R[1, 1] * y + R[1, 2] * z
        out[i, 5] = R[2, 0] * x + R[2, 1] * y + R[2, 2] * z


@numba.njit(cache=True, nogil=True)
def _pair_edges(a: F32, b: F32, edge_rel: float, out: npt.NDArray[np.bool_]) -> None:  # pragma: no cover - compiled
    """out[j] = a[j] and b[j] differ by more than ``edge_rel`` of the nearer one (symmetric in a, b)."""
    for j in range(a.shape[0]):
        out[j] = abs(b[j] - a[j]) > edge_rel * min(a[j], b[j])


@numba.njit(cache=True, nogil=True)
def _rgb_noise_row(
    src: npt.NDArray[np.uint8], u3: F32, amp: float, rgb_amp: int, dst: npt.NDArray[np.uint8], n: npt.NDArray[np.int32]
) -> None:  # pragma: no cover - compiled
    """dst[j] = clip(src[j] + int(u3[3j + 1] · amp) - rgb_amp, 0, 255), one offset for the 3 channels."""
    w = src.shape[0]
    for j in range(w):
        n[j] = np.int32(u3[3 * j + 1] * amp) - np.int32(rgb_amp)
    s = src.reshape(-1)
    d = dst.reshape(-1)
    for j in range(w):
        nj = n[j]
        for c in range(3):
            x = np.int32(s[3 * j + c]) + nj
            x = x if x > 0 else np.int32(0)
            x = x if x < 255 else np.int32(255)
            d[3 * j + c] = np.uint8(x)


@numba.njit(cache=True, nogil=True)
def _depth_row(
    zi: F32,
    ci: npt.NDArray[np.uint8],
    n3: F32,
    u3: F32,
    left: npt.NDArray[np.bool_],
    right: npt.NDArray[np.bool_],
    up: npt.NDArray[np.bool_],
    down: npt.NDArray[np.bool_],
    min_r: float,
    max_r: float,
    k: float,
    dark_luma: float,
    dark_p: float,
    far_start: float,
    far_span: float,
    speckle_p: float,
    mm: npt.NDArray[np.uint16],
) -> None:  # pragma: no cover - compiled
    """One row of the depth model, holes as selects (no branch): millimetres, 0 = hole."""
    for j in range(zi.shape[0]):
        luma = 0.299 * ci[j, 0] + 0.587 * ci[j, 1] + 0.114 * ci[j, 2]
        u = u3[3 * j]
        d = zi[j]
        v = d + n3[3 * j] * k * d * d  # z + N(0, 1) · k z²
        hole = (
            (d < min_r)
            | (d > max_r)
            | left[j]
            | right[j]
            | up[j]
            | down[j]
            | ((luma < dark_luma) & (u < dark_p))
            | ((d > far_start) & (u < 0.9 * min(1.0, (d - far_start) / far_span)))
            | (u3[3 * j + 2] < speckle_p)
            | (v < min_r)
            | (v > max_r)
        )
        q = np.uint16(round(min(max(v, min_r), max_r) * 1000.0))  # clamped: a hole's value is unused
        mm[j] = np.uint16(0) if hole else q


@numba.njit(cache=True, nogil=True)
def depth_noise(
    z: F32,
    rgb: npt.NDArray[np.uint8],
    tab_n: F32,
    tab_u: F32,
    offset: int,
    rgb_amp: int,
    min_r: float,
    max_r: float,
    k: float,
    edge_rel: float,
    dark_luma: float,
    dark_p: float,
    far_start: float,
    speckle_p: float,
    out: F32,
    out_mm: npt.NDArray[np.uint16],
    rgb_out: npt.NDArray[np.uint8],
) -> None:  # pragma: no cover - compiled
    """The RGB-D sensor model (see rover.rgbd_noise), a row at a time. Random numbers come from
    pre-drawn tables (N(0,1) and U(0,1), power-of-two length) read from a per-frame random offset:
    pixel p uses entries ``offset + 3p`` (+ 0: the dark and far holes' U and the depth noise's N,
    + 1: the colour noise, + 2: speckle), wrapping round at the end.

    Writes the depth in millimetres (``out_mm``, 0 = hole) and, when ``out`` is not empty, in
    metres (float32 of mm / 1000). Every test and sum is the per-pixel reference's
    (``tests/test_vehicles.py``), in its precision, so the frame is the same bit for bit; the work
    is arranged so that the compiler vectorises it: a depth edge is a property of a pair of
    neighbours (worked out once a pair, not from each side), and the holes are selects."""
    size = tab_n.shape[0]
    mask = size - 1
    h, w = z.shape
    amp = float(2 * rgb_amp + 1)
    far_span = max(max_r - far_start, 1e-6)
    horiz = np.zeros(w + 1, np.bool_)  # horiz[j + 1]: the pair (j, j + 1) of the row; horiz[0] = horiz[w] = False
    up = np.zeros(w, np.bool_)  # the pair (row - 1, row) of each column
    down = np.zeros(w, np.bool_)  # the pair (row, row + 1)
    wrap_n = np.empty(3 * w, np.float32)
    wrap_u = np.empty(3 * w, np.float32)
    noise = np.empty(w, np.int32)
    for i in range(h):
        zi = z[i]
        if i + 1 < h:
            _pair_edges(zi, z[i + 1], edge_rel, down)
        else:
            down[:] = False
        _pair_edges(zi[:-1], zi[1:], edge_rel, horiz[1:w])
        k0 = (offset + i * w * 3) & mask
        if k0 + 3 * w <= size:
            n3 = tab_n[k0 : k0 + 3 * w]
            u3 = tab_u[k0 : k0 + 3 * w]
        else:  # the row's numbers wrap round the tables' end
            for t in range(3 * w):
                wrap_n[t] = tab_n[(k0 + t) & mask]
                wrap_u[t] = tab_u[(k0 + t) & mask]
            n3 = wrap_n
            u3 = wrap_u
        if rgb_amp > 0:
            _rgb_noise_row(rgb[i], u3, amp, rgb_amp, rgb_out[i], noise)
        else:
            rgb_out[i] = rgb[i]
        mi = out_mm[i]
        _depth_row(
            zi,
            rgb[i],
            n3,
            u3,
            horiz[:w],
            horiz[1:],
            up,
            down,
            min_r,
            max_r,
            k,
            dark_luma,
            dark_p,
            far_start,
            far_span,
            speckle_p,
            mi,
        )
        if out.size > 0:
            oi = out[i]
            for j in range(w):
                oi[j] = np.float32(mi[j] / 1000.0)
        up, down = down, up


@numba.njit(cache=True, nogil=True)
def rgba_to_rgb(rgba: npt.NDArray[np.uint8], out: npt.NDArray[np.uint8]) -> None:  # pragma: no cover - compiled
    """out = rgba[..., :3] (H x W x 4 -> H x W x 3, contiguous)."""
    h, w = rgba.shape[0], rgba.shape[1]
    for i in range(h):
        src = rgba[i]
        dst = out[i]
        for j in range(w):
            dst[j, 0] = src[j, 0]
            dst[j, 1] = src[j, 1]
            dst[j, 2] = src[j, 2]


@numba.njit(cache=True, nogil=True)
def i420_planes(yuv: npt.NDArray[np.uint8], out: npt.NDArray[np.uint8]) -> None:  # pragma: no cover - compiled
    """Planar YUV 4:2:0 ((3H/2) x W: Y, then U, then V) of per-pixel Y, U, V (H x W x >= 3, even size):
    Y as it is, U and V the rounded mean of each 2 x 2 block."""
    h, w = yuv.shape[0], yuv.shape[1]
    flat = out.reshape(-1)
    n = h * w
    q = n // 4
    for i in range(h):
        for j in range(w):
            flat[i * w + j] = yuv[i, j, 0]
    for i in range(h // 2):
        for j in range(w // 2):
            k = i * (w // 2) + j
            for c in range(1, 3):
                s = (
                    np.int32(yuv[2 * i, 2 * j, c])
                    + np.int32(yuv[2 * i, 2 * j + 1, c])
                    + np.int32(yuv[2 * i + 1, 2 * j, c])
                    + np.int32(yuv[2 * i + 1, 2 * j + 1, c])
                )
                flat[n + (c - 1) * q + k] = np.uint8((s + 2) >> 2)
