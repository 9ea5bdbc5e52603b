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
