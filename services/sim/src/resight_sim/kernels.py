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
    rgb_out: npt.NDArray[np.uint8],
) -> None:  # pragma: no cover - compiled
    """The RGB-D sensor model in one pass (see rover.rgbd_noise). Random numbers come from
    pre-drawn tables (N(0,1) and U(0,1), power-of-two length) read from a per-frame random offset."""
    mask = tab_n.shape[0] - 1
    h, w = z.shape
    for i in range(h):
        for j in range(w):
            r, g, b = rgb[i, j, 0], rgb[i, j, 1], rgb[i, j, 2]
            luma = 0.299 * r + 0.587 * g + 0.114 * b
            k0 = (offset + (i * w + j) * 3) & mask
            u = tab_u[k0]
            if rgb_amp > 0:
                n = int(tab_u[(k0 + 1) & mask] * (2 * rgb_amp + 1)) - rgb_amp
                rgb_out[i, j, 0] = min(255, max(0, int(r) + n))
                rgb_out[i, j, 1] = min(255, max(0, int(g) + n))
                rgb_out[i, j, 2] = min(255, max(0, int(b) + n))
            else:
                rgb_out[i, j, 0] = r
                rgb_out[i, j, 1] = g
                rgb_out[i, j, 2] = b
            d = z[i, j]
            out[i, j] = 0.0
            if d < min_r or d > max_r:
                continue
            # depth edge: a relative jump to any 4-neighbour
            edge = False
            if j + 1 < w and abs(z[i, j + 1] - d) > edge_rel * min(d, z[i, j + 1]):
                edge = True
            elif j > 0 and abs(z[i, j - 1] - d) > edge_rel * min(d, z[i, j - 1]):
                edge = True
            elif i + 1 < h and abs(z[i + 1, j] - d) > edge_rel * min(d, z[i + 1, j]):
                edge = True
            elif i > 0 and abs(z[i - 1, j] - d) > edge_rel * min(d, z[i - 1, j]):
                edge = True
            if edge:
                continue
            if luma < dark_luma and u < dark_p:
                continue
            if d > far_start and u < 0.9 * min(1.0, (d - far_start) / max(max_r - far_start, 1e-6)):
                continue
            if tab_u[(k0 + 2) & mask] < speckle_p:
                continue
            v = d + tab_n[k0] * k * d * d
            if v < min_r or v > max_r:
                continue
            out[i, j] = np.float32(round(v * 1000.0) / 1000.0)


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
