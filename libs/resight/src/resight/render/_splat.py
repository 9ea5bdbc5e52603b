"""numba kernels of the surfel splatting renderer (private; use :func:`resight.render.render`).

Every pixel holds one 64-bit key, (float32 inverse depth bits << 32) | surfel row, 0 = empty: the
largest key is the nearest surfel, so drawing is one branch-free ``max`` per pixel and the picture
does not depend on the order the surfels are drawn in (equal depths go to the higher row).

1. ``_blocks``: each block of ``PointMap.BLOCK`` consecutive surfels has a bounding box; the box
   (clipped to the near plane) is projected to the screen rectangle its splats can touch and to the
   nearest inverse depth they can have. A block whose rectangle misses the image or whose depth
   range misses [near, far] is skipped (frustum culling); the rest are drawn nearest first.
2. ``_splat``: thread k draws the blocks k, k + T, k + 2T, ... of that order into its own key
   buffer (no atomics; ``_merge`` takes the per-pixel maximum, so the picture is the same on any
   number of threads). The blocks are drawn in rounds; before every round but the first a thread
   builds the farthest key of each ``TILE`` x ``TILE`` tile of its buffer (hierarchical z) and skips
   the blocks, and then the single surfels, that are behind every pixel they could touch: they
   would lose every comparison, so culling changes no pixel (``render(cull=False)`` is the
   reference). A surfel is drawn as the ellipse its disc projects to (first order), with per-pixel
   depth where the pixel's ray meets the surfel's plane.
3. ``_cover`` counts the drawn pixels around every pixel (two sliding sums); ``_fill`` resolves the
   keys into depth, ids and colour: pixels left empty whose neighbourhood is mostly covered, or
   that have cover on both sides in their row or column (gaps on grazing surfaces), take the
   nearest neighbour's surfel (depth re-intersected with that surfel's plane at this pixel).

Where the time goes (one thread, a 640 x 480 view of the 1.16 M-surfel bench room, ~14 ms): about
half in the pixel loop (~1.4 M pixels tested for 0.3 M shown: a fused surface is 2-3 surfels deep,
and those layers are within the depth noise of each other, so no culling can skip them), a third in
the per-surfel setup (~0.2 M surfels drawn), the rest in the fill (~1.5 ms) and the frustum test.
"""

from __future__ import annotations

import numba as nb
import numpy as np

TILE = 8  # px, side of a hierarchical-z tile
_MARGIN = 1.0 + 1e-5  # slack on the culling bounds (float rounding of the projection)
_EMPTY_TILE = np.uint64(0xFFFFFFFFFFFFFFFF)
_LOW = np.uint64(0xFFFFFFFF)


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


@nb.njit(cache=True)
def _blocks(
    lo: np.ndarray,
    hi: np.ndarray,
    rmax: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    near: float,
    far: float,
    max_r_px: float,
    width: int,
    height: int,
    rects: np.ndarray,
    izmax: np.ndarray,
) -> np.ndarray:
    """Per block: the screen rectangle (u0, u1, v0, v1) its splats can touch, the largest inverse
    depth they can have, and whether it can be seen at all (returned)."""
    nb_ = lo.shape[0]
    visible = np.zeros(nb_, dtype=np.bool_)
    cz = np.empty(8)
    cu = np.empty(8)
    cv = np.empty(8)
    for b in range(nb_):
        # the 8 corners of the box in the camera frame
        zmin = np.inf
        zmax = -np.inf
        for c in range(8):
            x = hi[b, 0] if c & 1 else lo[b, 0]
            y = hi[b, 1] if c & 2 else lo[b, 1]
            w = hi[b, 2] if c & 4 else lo[b, 2]
            xc = R[0, 0] * x + R[0, 1] * y + R[0, 2] * w + t[0]
            yc = R[1, 0] * x + R[1, 1] * y + R[1, 2] * w + t[1]
            zc = R[2, 0] * x + R[2, 1] * y + R[2, 2] * w + t[2]
            cz[c] = zc
            cu[c] = xc
            cv[c] = yc
            zmin = min(zmin, zc)
            zmax = max(zmax, zc)
        # surfel centres outside [near, far] are not drawn
        if zmax < near or zmin > far:
            continue
        # the projection of the box clipped to z >= near: its corners there and the points where
        # its edges cross the near plane
        umin = np.inf
        umax = -np.inf
        vmin = np.inf
        vmax = -np.inf
        for c in range(8):
            if cz[c] >= near:
                u = fx * cu[c] / cz[c] + cx
                v = fy * cv[c] / cz[c] + cy
                umin = min(umin, u)
                umax = max(umax, u)
                vmin = min(vmin, v)
                vmax = max(vmax, v)
            for bit in (1, 2, 4):  # the 12 edges, each once from its lower corner
                if c & bit:
                    continue
                d = c | bit
                if (cz[c] < near) != (cz[d] < near):
                    s = (near - cz[c]) / (cz[d] - cz[c])
                    u = fx * (cu[c] + s * (cu[d] - cu[c])) / near + cx
                    v = fy * (cv[c] + s * (cv[d] - cv[c])) / near + cy
                    umin = min(umin, u)
                    umax = max(umax, u)
                    vmin = min(vmin, v)
                    vmax = max(vmax, v)
        # a splat reaches at most max_r_px from its centre
        pad = max_r_px + 1.0
        u0 = max(0.0, np.floor(umin - pad))
        u1 = min(width - 1.0, np.ceil(umax + pad))
        v0 = max(0.0, np.floor(vmin - pad))
        v1 = min(height - 1.0, np.ceil(vmax + pad))
        if u0 > u1 or v0 > v1:
            continue
        rects[b, 0] = int(u0)
        rects[b, 1] = int(u1)
        rects[b, 2] = int(v0)
        rects[b, 3] = int(v1)
        znear = zmin - rmax[b]
        izmax[b] = _MARGIN / znear if znear > near else _MARGIN / near
        visible[b] = True
    return visible


@nb.njit(cache=True, inline="always")
def _hidden(tiles: np.ndarray, u0: int, u1: int, v0: int, v1: int, key: np.uint64) -> bool:
    """Whether every pixel in the rectangle already holds a key of at least ``key``."""
    for ty in range(v0 // TILE, v1 // TILE + 1):
        for tx in range(u0 // TILE, u1 // TILE + 1):
            if tiles[ty, tx] < key:
                return False
    return True


@nb.njit(cache=True)
def _build_tiles(zkey: np.ndarray, tiles: np.ndarray) -> None:
    """tiles[ty, tx] = the smallest key (the farthest pixel, 0 = a pixel still empty) of its pixels."""
    height, width = zkey.shape
    nty, ntx = tiles.shape
    for ty in range(nty):
        for tx in range(ntx):
            tiles[ty, tx] = _EMPTY_TILE
        for vv in range(ty * TILE, min(height, (ty + 1) * TILE)):
            for tx in range(ntx):
                m = tiles[ty, tx]
                for uu in range(tx * TILE, min(width, (tx + 1) * TILE)):
                    m = min(m, zkey[vv, uu])
                tiles[ty, tx] = m


@nb.njit(cache=True, inline="always")
def _depth_key(iz: float) -> np.uint64:
    """The float32 bits of inverse depth ``iz`` > 0 in a key's high half (positive floats order as
    their bits do)."""
    return np.uint64(np.float32(iz).view(np.uint32)) << np.uint64(32)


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
    order: np.ndarray,
    rects: np.ndarray,
    izmax: np.ndarray,
    block_size: int,
    round_ends: np.ndarray,
    cull: bool,
    zkeys: np.ndarray,
    tiles: np.ndarray,
    stats: np.ndarray,
) -> None:
    """Splat the blocks ``order`` (rows ``b*block_size ...`` of block b), thread k the blocks
    ``order[k::T]`` into ``zkeys[k]``: per pixel the key (float32 inverse depth bits << 32) |
    surfel row, 0 = empty; the largest key wins (the nearest surfel; equal depths go to the
    higher row, so the picture does not depend on the drawing order). Inverse depth is affine
    along a plane, so the per-pixel plane depth needs no division. ``round_ends``: where in
    ``order`` each round ends; with ``cull`` every round after the first skips what the thread's
    hierarchical z (``tiles[k]``) of the rounds before hides. ``stats[k]``: thread k's blocks
    culled, surfels culled, surfels drawn, pixels tested (bounding boxes).
    """
    nthreads, height, width = zkeys.shape
    n = pts.shape[0]
    ifx = 1.0 / fx
    ify = 1.0 / fy
    r00, r01, r02 = R[0, 0], R[0, 1], R[0, 2]
    r10, r11, r12 = R[1, 0], R[1, 1], R[1, 2]
    r20, r21, r22 = R[2, 0], R[2, 1], R[2, 2]
    t0, t1, t2 = t[0], t[1], t[2]
    dilate2 = dilate_px * dilate_px
    fx2 = fx * fx
    fy2 = fy * fy
    fxy = fx * fy
    pad = max_r_px + 1.0
    for k in nb.prange(nthreads):
        zkey = zkeys[k]
        zflat = zkey.reshape(-1)
        tile = tiles[k]
        # counted in locals, stored once (threads writing neighbouring cells would share a cache line)
        n_blocks_culled = 0
        n_culled = 0
        n_drawn = 0
        n_pixels = 0
        start = 0
        for r in range(round_ends.shape[0]):
            end = round_ends[r]
            test = cull and r > 0
            if test:
                _build_tiles(zkey, tile)
            for j in range(start + (k - start) % nthreads, end, nthreads):
                b = order[j]
                if test and _hidden(tile, rects[b, 0], rects[b, 1], rects[b, 2], rects[b, 3], _depth_key(izmax[b])):
                    n_blocks_culled += 1
                    continue
                for i in range(np.uint64(b * block_size), np.uint64(min(n, (b + 1) * block_size))):
                    x = pts[i, 0]
                    y = pts[i, 1]
                    w = pts[i, 2]
                    zc = r20 * x + r21 * y + r22 * w + t2
                    if zc < near or zc > far:
                        continue
                    xc = r00 * x + r01 * y + r02 * w + t0
                    yc = r10 * x + r11 * y + r12 * w + t1
                    inv = 1.0 / zc
                    xz = xc * inv
                    yz = yc * inv
                    u = fx * xz + cx
                    v = fy * yz + cy
                    # a splat reaches at most max_r_px from its centre
                    if u < -pad or u > width + pad or v < -pad or v > height + pad:
                        continue
                    rw = rad[i]
                    # surfel plane n·X = c in the camera frame
                    nwx = nrm[i, 0]
                    nwy = nrm[i, 1]
                    nwz = nrm[i, 2]
                    ncx = r00 * nwx + r01 * nwy + r02 * nwz
                    ncy = r10 * nwx + r11 * nwy + r12 * nwz
                    ncz = r20 * nwx + r21 * nwy + r22 * nwz
                    # the disc's image is (to first order) the ellipse dᵀ Σ⁻¹ d <= 1, Σ = r² J Jᵀ + s² I,
                    # J = d(u, v)/d(plane coordinates) at the centre, s = dilation against cracks; with
                    # P = d(u, v)/dX the projection's Jacobian, J Jᵀ = P (I - n nᵀ) Pᵀ = P Pᵀ - (P n)(P n)ᵀ
                    pa = fx * (ncx - xz * ncz) * inv
                    pb = fy * (ncy - yz * ncz) * inv
                    r2 = rw * rw
                    i2 = inv * inv
                    suu = r2 * (fx2 * (1.0 + xz * xz) * i2 - pa * pa) + dilate2
                    svv = r2 * (fy2 * (1.0 + yz * yz) * i2 - pb * pb) + dilate2
                    ev = min(np.sqrt(svv), max_r_px)
                    v0 = max(int(np.ceil(v - ev)), 0)
                    v1 = min(int(np.floor(v + ev)), height - 1)
                    if v0 > v1:
                        continue
                    eu = min(np.sqrt(suu), max_r_px)
                    u0 = max(int(np.ceil(u - eu)), 0)
                    u1 = min(int(np.floor(u + eu)), width - 1)
                    if u0 > u1:
                        continue
                    iz_lo = 1.0 / (zc + rw)
                    iz_hi = 1.0 / (zc - rw) if zc - rw > near else 1.0 / near
                    if test and _hidden(tile, u0, u1, v0, v1, _depth_key(iz_hi * _MARGIN)):
                        n_culled += 1
                        continue
                    suv = r2 * (fxy * xz * yz * i2 - pa * pb)
                    det = suu * svv - suv * suv
                    if det <= 1e-12:
                        continue
                    idet = 1.0 / det
                    qa = svv * idet
                    qb = -2.0 * suv * idet
                    qc = suu * idet
                    n_drawn += 1
                    # along a pixel ray (px, py, 1)·z the plane is hit at 1/z = (ncx px + ncy py + ncz) / c:
                    # inverse depth is affine in the pixel coordinates
                    c = ncx * xc + ncy * yc + ncz * zc
                    if c > -1e-6 and c < 1e-6:
                        ia = 0.0
                        ib = 0.0
                        ic = inv
                    else:
                        ic_ = 1.0 / c
                        ia = ncx * ifx * ic_
                        ib = ncy * ify * ic_
                        ic = (ncz - ncx * cx * ifx - ncy * cy * ify) * ic_
                    n_pixels += (u1 - u0 + 1) * (v1 - v0 + 1)
                    row_id = np.uint64(i)
                    for vv in range(v0, v1 + 1):
                        dv = vv - v
                        # inside the ellipse: qa du² + qb dv du + qc dv² <= 1
                        lin = qb * dv
                        cst = qc * dv * dv - 1.0
                        du = u0 - u
                        iz = ia * u0 + ib * vv + ic
                        # branch-free, unsigned flat index (no negative-index wraparound): a pixel
                        # outside the ellipse offers key 0, which never wins
                        base = np.uint64(vv * width)
                        for uu in range(np.uint64(u0), np.uint64(u1 + 1)):
                            key = _depth_key(min(max(iz, iz_lo), iz_hi)) | row_id
                            key = key if (qa * du + lin) * du + cst <= 0.0 else np.uint64(0)
                            zflat[base + uu] = max(zflat[base + uu], key)
                            du += 1.0
                            iz += ia
            start = end
        stats[k, 0] = n_blocks_culled
        stats[k, 1] = n_culled
        stats[k, 2] = n_drawn
        stats[k, 3] = n_pixels


@nb.njit(parallel=True, cache=True)
def _merge(zkeys: np.ndarray) -> None:
    """zkeys[0] = the largest key of every thread's buffer, per pixel."""
    nthreads, height, width = zkeys.shape
    for vv in nb.prange(height):
        for k in range(1, nthreads):
            for uu in range(width):
                zkeys[0, vv, uu] = max(zkeys[0, vv, uu], zkeys[k, vv, uu])


@nb.njit(parallel=True, cache=True)
def _cover(zkey: np.ndarray, win: int, rows: np.ndarray, cover: np.ndarray) -> None:
    """cover[v, u] = how many pixels of the (2·win + 1)² window around (v, u) are drawn: sliding
    sums along the rows (into ``rows``), then down the columns."""
    height, width = zkey.shape
    for vv in nb.prange(height):
        c = 0
        for uu in range(min(win, width)):
            c += zkey[vv, uu] != 0
        for uu in range(width):
            if uu + win < width:
                c += zkey[vv, uu + win] != 0
            if uu - win - 1 >= 0:
                c -= zkey[vv, uu - win - 1] != 0
            rows[vv, uu] = c
    acc = np.zeros(width, np.int32)
    for vv in range(min(win, height)):
        for uu in range(width):
            acc[uu] += rows[vv, uu]
    for vv in range(height):
        if vv + win < height:
            for uu in range(width):
                acc[uu] += rows[vv + win, uu]
        if vv - win - 1 >= 0:
            for uu in range(width):
                acc[uu] -= rows[vv - win - 1, uu]
        for uu in range(width):
            cover[vv, uu] = acc[uu]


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
    zkey: np.ndarray,
    cover: np.ndarray,
    win: int,
    min_neighbours: int,
    depth_out: np.ndarray,
    ids_out: np.ndarray,
    color_out: np.ndarray,
    want_color: bool,
) -> int:
    """Resolve the keys into depth / ids / colour, filling small holes. Returns valid pixels.

    ``cover``: :func:`_cover` of ``zkey``, the drawn pixels around each pixel (an empty pixel far from
    everything drawn is told so by one read instead of a (2·win + 1)² scan)."""
    height, width = zkey.shape
    ifx = 1.0 / fx
    ify = 1.0 / fy
    count = np.zeros(height, dtype=np.int64)
    for vv in nb.prange(height):
        for uu in range(width):
            key = zkey[vv, uu]
            i = np.int64(key & _LOW) if key else -1
            if i < 0 and win > 0:
                if cover[vv, uu] == 0:
                    depth_out[vv, uu] = 0.0
                    ids_out[vv, uu] = -1
                    if want_color:
                        color_out[vv, uu, 0] = 0
                        color_out[vv, uu, 1] = 0
                        color_out[vv, uu, 2] = 0
                    continue
                best = np.uint64(0)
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
                        kj = zkey[y, x]
                        if kj:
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
                            best = max(best, kj)  # the nearest neighbour
                # a mostly covered neighbourhood, or a gap with cover on both sides (the thin
                # stripes of grazing surfaces); silhouettes do not grow (one side only)
                if best and (nbh >= min_neighbours or (up and down) or (left and right)):
                    i = np.int64(best & _LOW)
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
                depth_out[vv, uu] = 1.0 / np.uint32(key >> np.uint64(32)).view(np.float32)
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
    """How many threads the kernels run on in this thread (numba's setting)."""
    return int(nb.get_num_threads())


def set_threads(n: int) -> None:
    """Use ``n`` threads in this thread's next kernel calls (numba's setting is per calling thread)."""
    nb.set_num_threads(n)


def max_threads() -> int:
    """The most threads the kernels can use (``NUMBA_NUM_THREADS``)."""
    return int(nb.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]
