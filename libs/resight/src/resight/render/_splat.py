"""numba kernels of the surfel splatting renderer (private; use :func:`resight.render.render`).

1. ``_splat``: the surfels are cut into one chunk per thread; each thread projects its chunk
   (world → camera, frustum cull, splat radius in pixels from the surfel radius and its depth)
   into its own private z-buffer, so no two threads write the same memory and no atomics are
   needed. A pixel's depth is where its ray meets the surfel's plane (position + normal), so a
   tilted surface gets per-pixel depth rather than one depth per disc; the nearest surfel wins.
2. ``_merge``: the private z-buffers fold into one (nearest wins), parallel over rows.
3. ``_fill``: pixels left empty whose neighbourhood is mostly covered, or that have cover on
   both sides in their row or column (gaps on grazing surfaces), take the nearest neighbour's
   surfel (depth re-intersected with that surfel's plane at this pixel); colours are resolved
   from the winning surfel, parallel over rows.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True)
def _rows(k: int, nthreads: int, nblocks: int, block_visible: np.ndarray, block_size: int, n: int) -> np.ndarray:
    """Row indices of the visible blocks thread k handles."""
    count = 0
    for b in range(k, nblocks, nthreads):
        if block_visible[b]:
            count += min(n, (b + 1) * block_size) - b * block_size
    out = np.empty(count, dtype=np.int64)
    j = 0
    for b in range(k, nblocks, nthreads):
        if block_visible[b]:
            for i in range(b * block_size, min(n, (b + 1) * block_size)):
                out[j] = i
                j += 1
    return out


@nb.njit(cache=True, fastmath=True, inline="always")
def _plane_depth(px: float, py: float, nx: float, ny: float, nz: float, c: float, zc: float, rad: float) -> float:
    """Depth of pixel ray (px, py, 1) hitting plane n·X = c, clamped to zc ± rad."""
    den = nx * px + ny * py + nz
    if den > -1e-3 and den < 1e-3:
        return zc
    z = c / den
    if z < zc - rad:
        return zc - rad
    if z > zc + rad:
        return zc + rad
    return z


@nb.njit(parallel=True, cache=True, fastmath=True)
def _splat(
    pts: np.ndarray,
    nrm: np.ndarray,
    rad: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    near: float,
    far: float,
    max_r_px: float,
    dilate_px: float,
    block_visible: np.ndarray,
    block_size: int,
    zbufs: np.ndarray,
    ibufs: np.ndarray,
) -> None:
    """Splat the surfels of visible blocks (rows ``b*block_size ...``) into ``zbufs.shape[0]``
    private buffers; thread k takes blocks k, k + T, k + 2T, ... (balanced, no shared writes).

    The buffers hold inverse depth (0 = empty, larger = nearer), so the per-pixel plane depth
    needs no division.
    """
    nchunks, height, width = zbufs.shape
    n = pts.shape[0]
    ifx = 1.0 / fx
    ify = 1.0 / fy
    r00, r01, r02 = R[0, 0], R[0, 1], R[0, 2]
    r10, r11, r12 = R[1, 0], R[1, 1], R[1, 2]
    r20, r21, r22 = R[2, 0], R[2, 1], R[2, 2]
    t0, t1, t2 = t[0], t[1], t[2]
    dilate2 = dilate_px * dilate_px
    nblocks = block_visible.shape[0]
    for k in nb.prange(nchunks):
        zbuf = zbufs[k]
        ibuf = ibufs[k]
        for i in _rows(k, nchunks, nblocks, block_visible, block_size, n):
            x = pts[i, 0]
            y = pts[i, 1]
            w = pts[i, 2]
            zc = r20 * x + r21 * y + r22 * w + t2
            if zc < near or zc > far:
                continue
            xc = r00 * x + r01 * y + r02 * w + t0
            yc = r10 * x + r11 * y + r12 * w + t1
            inv = 1.0 / zc
            u = fx * xc * inv + cx
            v = fy * yc * inv + cy
            rw = rad[i]
            # surfel plane n·X = c in the camera frame
            nwx = nrm[i, 0]
            nwy = nrm[i, 1]
            nwz = nrm[i, 2]
            ncx = r00 * nwx + r01 * nwy + r02 * nwz
            ncy = r10 * nwx + r11 * nwy + r12 * nwz
            ncz = r20 * nwx + r21 * nwy + r22 * nwz
            # the disc's image is (to first order) the ellipse dᵀ Σ⁻¹ d <= 1, Σ = r² J Jᵀ + s² I,
            # J = d(u, v)/d(plane coordinates) at the centre; s = dilation against cracks
            if abs(ncx) < 0.9:
                ax, ay, az = 1.0, 0.0, 0.0
            else:
                ax, ay, az = 0.0, 1.0, 0.0
            t1x = ncy * az - ncz * ay
            t1y = ncz * ax - ncx * az
            t1z = ncx * ay - ncy * ax
            tn = 1.0 / np.sqrt(t1x * t1x + t1y * t1y + t1z * t1z)
            t1x *= tn
            t1y *= tn
            t1z *= tn
            t2x = ncy * t1z - ncz * t1y
            t2y = ncz * t1x - ncx * t1z
            t2z = ncx * t1y - ncy * t1x
            xz = xc * inv
            yz = yc * inv
            j11 = fx * (t1x - xz * t1z) * inv
            j21 = fy * (t1y - yz * t1z) * inv
            j12 = fx * (t2x - xz * t2z) * inv
            j22 = fy * (t2y - yz * t2z) * inv
            r2 = rw * rw
            suu = r2 * (j11 * j11 + j12 * j12) + dilate2
            svv = r2 * (j21 * j21 + j22 * j22) + dilate2
            suv = r2 * (j11 * j21 + j12 * j22)
            det = suu * svv - suv * suv
            if det <= 1e-12:
                continue
            qa = svv / det
            qb = -2.0 * suv / det
            qc = suu / det
            eu = np.sqrt(suu)
            ev = np.sqrt(svv)
            if eu > max_r_px:
                eu = max_r_px
            if ev > max_r_px:
                ev = max_r_px
            v0 = int(np.ceil(v - ev))
            v1 = int(np.floor(v + ev))
            u0 = int(np.ceil(u - eu))
            u1 = int(np.floor(u + eu))
            if v0 < 0:
                v0 = 0
            if v1 > height - 1:
                v1 = height - 1
            if u0 < 0:
                u0 = 0
            if u1 > width - 1:
                u1 = width - 1
            if v0 > v1 or u0 > u1:
                continue
            # along a pixel ray (px, py, 1)·z the plane is hit at 1/z = (ncx px + ncy py + ncz) / c:
            # inverse depth is affine in the pixel coordinates
            c = ncx * xc + ncy * yc + ncz * zc
            iz_lo = 1.0 / (zc + rw)
            iz_hi = 1.0 / (zc - rw) if zc - rw > near else 1.0 / near
            if c > -1e-6 and c < 1e-6:
                ia = 0.0
                ib = 0.0
                ic = inv
            else:
                ic_ = 1.0 / c
                ia = ncx * ifx * ic_
                ib = ncy * ify * ic_
                ic = (ncz - ncx * cx * ifx - ncy * cy * ify) * ic_
            inv2qa = 0.5 / qa
            for vv in range(v0, v1 + 1):
                dv = vv - v
                row = ib * vv + ic
                # the ellipse's span on this row: qa du² + qb dv du + qc dv² <= 1
                lin = qb * dv
                disc = lin * lin - 4.0 * qa * (qc * dv * dv - 1.0)
                if disc < 0.0:
                    continue
                sq = np.sqrt(disc)
                a = int(np.ceil(u + (-lin - sq) * inv2qa))
                b = int(np.floor(u + (-lin + sq) * inv2qa))
                if a < u0:
                    a = u0
                if b > u1:
                    b = u1
                for uu in range(a, b + 1):
                    iz = ia * uu + row
                    if iz < iz_lo:
                        iz = iz_lo
                    elif iz > iz_hi:
                        iz = iz_hi
                    if iz > zbuf[vv, uu]:
                        zbuf[vv, uu] = iz
                        ibuf[vv, uu] = i


@nb.njit(parallel=True, cache=True)
def _merge(zbufs: np.ndarray, ibufs: np.ndarray) -> None:
    """Fold the private inverse-depth buffers into zbufs[0] / ibufs[0] (nearest wins)."""
    nchunks, height, width = zbufs.shape
    for vv in nb.prange(height):
        for k in range(1, nchunks):
            for uu in range(width):
                if zbufs[k, vv, uu] > zbufs[0, vv, uu]:
                    zbufs[0, vv, uu] = zbufs[k, vv, uu]
                    ibufs[0, vv, uu] = ibufs[k, vv, uu]


@nb.njit(parallel=True, cache=True, fastmath=True)
def _fill(
    pts: np.ndarray,
    nrm: np.ndarray,
    rad: np.ndarray,
    colors: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    zbuf: np.ndarray,
    ibuf: np.ndarray,
    win: int,
    min_neighbours: int,
    depth_out: np.ndarray,
    ids_out: np.ndarray,
    color_out: np.ndarray,
    want_color: bool,
) -> int:
    """Resolve the z-buffer into depth / ids / colour, filling small holes. Returns valid pixels."""
    height, width = zbuf.shape
    ifx = 1.0 / fx
    ify = 1.0 / fy
    count = np.zeros(height, dtype=np.int64)
    for vv in nb.prange(height):
        for uu in range(width):
            i = ibuf[vv, uu]
            if i < 0 and win > 0:
                best = 0.0
                nbh = 0
                up = False
                down = False
                left = False
                right = False
                for dv in range(-win, win + 1):
                    y = vv + dv
                    if y < 0 or y >= height:
                        continue
                    for du in range(-win, win + 1):
                        x = uu + du
                        if x < 0 or x >= width:
                            continue
                        j = ibuf[y, x]
                        if j >= 0:
                            nbh += 1
                            if du == 0:
                                if dv < 0:
                                    up = True
                                else:
                                    down = True
                            elif dv == 0:
                                if du < 0:
                                    left = True
                                else:
                                    right = True
                            if zbuf[y, x] > best:
                                best = zbuf[y, x]
                                i = j
                # a mostly covered neighbourhood, or a gap with cover on both sides (the thin
                # stripes of grazing surfaces); silhouettes do not grow (one side only)
                if nbh < min_neighbours and not ((up and down) or (left and right)):
                    i = -1
                if i >= 0:
                    # re-intersect the neighbour's surfel plane at this pixel
                    x = pts[i, 0]
                    y2 = pts[i, 1]
                    w = pts[i, 2]
                    zc = R[2, 0] * x + R[2, 1] * y2 + R[2, 2] * w + t[2]
                    xc = R[0, 0] * x + R[0, 1] * y2 + R[0, 2] * w + t[0]
                    yc = R[1, 0] * x + R[1, 1] * y2 + R[1, 2] * w + t[1]
                    ncx = R[0, 0] * nrm[i, 0] + R[0, 1] * nrm[i, 1] + R[0, 2] * nrm[i, 2]
                    ncy = R[1, 0] * nrm[i, 0] + R[1, 1] * nrm[i, 1] + R[1, 2] * nrm[i, 2]
                    ncz = R[2, 0] * nrm[i, 0] + R[2, 1] * nrm[i, 1] + R[2, 2] * nrm[i, 2]
                    c = ncx * xc + ncy * yc + ncz * zc
                    z = _plane_depth((uu - cx) * ifx, (vv - cy) * ify, ncx, ncy, ncz, c, zc, 2.0 * rad[i])
                    depth_out[vv, uu] = z
                    ids_out[vv, uu] = i
                else:
                    depth_out[vv, uu] = 0.0
                    ids_out[vv, uu] = -1
            elif i >= 0:
                depth_out[vv, uu] = 1.0 / zbuf[vv, uu]
                ids_out[vv, uu] = i
            else:
                depth_out[vv, uu] = 0.0
                ids_out[vv, uu] = -1
            if i >= 0:
                count[vv] += 1
                if want_color:
                    color_out[vv, uu, 0] = colors[i, 0]
                    color_out[vv, uu, 1] = colors[i, 1]
                    color_out[vv, uu, 2] = colors[i, 2]
            elif want_color:
                color_out[vv, uu, 0] = 0
                color_out[vv, uu, 1] = 0
                color_out[vv, uu, 2] = 0
    return int(count.sum())


def threads() -> int:
    """How many threads the kernels run on (numba's setting)."""
    return int(nb.get_num_threads())


def set_threads(n: int) -> None:
    """Use ``n`` threads in this thread's next kernel calls (numba's setting is per calling thread)."""
    nb.set_num_threads(n)


def max_threads() -> int:
    """The most threads the kernels can use (``NUMBA_NUM_THREADS``)."""
    return int(nb.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]
