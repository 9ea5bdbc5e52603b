"""The coloured surfel map the renderer draws: voxel-fused points with normals, colour, radius, id.

Each voxel (``voxel_m`` on a side) holds at most one surfel: the weighted mean of every depth
sample that fell into it (position, normal, colour), its radius (the larger of the voxel's
half-diagonal in a plane and the pixel footprint of the sample) and a stable int64 id that never
changes once assigned (ids count up from 0 in integration order, so rebuilding a map from the
same keyframes in the same order yields the same ids).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from resight.geometry import check_intrinsics, inv_T
from resight.v1 import common_pb2

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]
I64 = npt.NDArray[np.int64]

_OFF = 1 << 20  # voxel index offset: ±2^20 voxels per axis
_MAX_WEIGHT = 1.0e4  # cap on a surfel's accumulated weight (Σ 1/z⁴), so later observations still count


def _voxel_keys(p: F32, voxel_m: float) -> I64:
    idx = np.floor(p / voxel_m).astype(np.int64) + _OFF
    if idx.size and (idx.min() < 0 or idx.max() >= 2 * _OFF):
        raise ValueError(f"points outside the map's addressable range (±{_OFF * voxel_m:.0f} m)")
    keys: I64 = (idx[:, 0] << 42) | (idx[:, 1] << 21) | idx[:, 2]
    return keys


def check_depth(depth_m: npt.NDArray[np.generic], intr: common_pb2.CameraIntrinsics, what: str = "depth") -> F32:
    """``depth_m`` as float32 metres, or ValueError naming what is wrong with it."""
    d = np.asarray(depth_m)
    if d.ndim != 2:
        raise ValueError(f"{what} must be a single-channel H x W image, got shape {d.shape}")
    if d.shape != (intr.height, intr.width):
        raise ValueError(f"{what} is {d.shape[1]}x{d.shape[0]} but the intrinsics say {intr.width}x{intr.height}")
    if d.dtype.kind != "f":
        raise ValueError(f"{what} must be float metres (got dtype {d.dtype}); scale 16-bit depth first")
    return d.astype(np.float32, copy=False)


def backproject(
    depth_m: F32, intr: common_pb2.CameraIntrinsics, *, max_depth_m: float = 8.0, edge_jump: float = 0.05
) -> tuple[F32, F32, npt.NDArray[np.bool_]]:
    """Camera-frame points, normals (facing the camera) and the mask of pixels kept.

    Pixels without depth, beyond ``max_depth_m`` or on a depth discontinuity (a neighbour's depth
    differs by more than ``edge_jump`` · z, the "flying pixels" of real sensors) are dropped.
    """
    h, w = depth_m.shape
    z = depth_m
    us = (np.arange(w, dtype=np.float32) - np.float32(intr.cx)) / np.float32(intr.fx)
    vs = (np.arange(h, dtype=np.float32) - np.float32(intr.cy)) / np.float32(intr.fy)
    P = np.empty((h, w, 3), np.float32)
    P[..., 0] = us[None, :] * z
    P[..., 1] = vs[:, None] * z
    P[..., 2] = z
    valid = (z > 0) & (z < max_depth_m) & np.isfinite(z)
    # central differences for normals; a pixel needs its four neighbours valid and continuous
    ok = np.zeros_like(valid)
    zc = z[1:-1, 1:-1]
    lim = edge_jump * zc
    cont = (
        valid[1:-1, 1:-1]
        & valid[1:-1, :-2]
        & valid[1:-1, 2:]
        & valid[:-2, 1:-1]
        & valid[2:, 1:-1]
        & (np.abs(z[1:-1, :-2] - zc) < lim)
        & (np.abs(z[1:-1, 2:] - zc) < lim)
        & (np.abs(z[:-2, 1:-1] - zc) < lim)
        & (np.abs(z[2:, 1:-1] - zc) < lim)
    )
    ok[1:-1, 1:-1] = cont
    dx = P[1:-1, 2:] - P[1:-1, :-2]
    dy = P[2:, 1:-1] - P[:-2, 1:-1]
    n = np.zeros_like(P)
    n[1:-1, 1:-1] = np.cross(dx, dy)
    pts = P[ok]
    nrm = n[ok]
    norm = np.linalg.norm(nrm, axis=1)
    good = norm > 1e-12
    pts, nrm, norm = pts[good], nrm[good], norm[good]
    nrm /= norm[:, None]
    flip = np.einsum("ij,ij->i", nrm, pts) > 0
    nrm[flip] *= -1.0
    mask = ok.copy()
    mask[ok] = good
    return pts, nrm, mask


@dataclass
class PointMap:
    """A surfel map. Arrays are parallel (row i of each is surfel i); ``version`` counts changes.

    Edit the arrays only through :meth:`integrate` (or bump ``version`` after editing them: the
    renderer caches per-version culling bounds, :meth:`block_boxes`).

    ``point_ids`` in a rendered :class:`~resight.render.View` are row indices into these arrays
    (valid for the ``version`` the view was rendered from): ``map.points[view.point_ids[v, u]]``
    is the 3-D world point behind pixel (u, v), ``map.ids[...]`` its stable id.
    """

    voxel_m: float = 0.01
    points: F32 = field(default_factory=lambda: np.zeros((0, 3), np.float32))  # world, metres
    colors: U8 = field(default_factory=lambda: np.zeros((0, 3), np.uint8))  # rgb
    normals: F32 = field(default_factory=lambda: np.zeros((0, 3), np.float32))  # unit, world
    radii: F32 = field(default_factory=lambda: np.zeros((0,), np.float32))  # metres
    ids: I64 = field(default_factory=lambda: np.zeros((0,), np.int64))  # stable ids
    weights: F32 = field(default_factory=lambda: np.zeros((0,), np.float32))
    version: int = 0
    next_id: int = 0
    _keys_sorted: I64 = field(default_factory=lambda: np.zeros((0,), np.int64), repr=False)
    _order: I64 = field(default_factory=lambda: np.zeros((0,), np.int64), repr=False)
    _blocks: tuple[int, F32, F32, F32] | None = field(default=None, repr=False)

    BLOCK = 512  # rows per culling block (new surfels are appended in Morton order, so blocks are compact)

    def __post_init__(self) -> None:
        if not (0.001 <= self.voxel_m <= 1.0):
            raise ValueError(f"voxel_m {self.voxel_m} outside 0.001..1 m")

    def __len__(self) -> int:
        return int(self.points.shape[0])

    # -- construction ---------------------------------------------------------------------------
    @classmethod
    def from_rgbd(
        cls,
        rgb: U8,
        depth_m: F32,
        intr: common_pb2.CameraIntrinsics,
        T_world_camera: F64,
        *,
        voxel_m: float = 0.01,
        max_depth_m: float = 8.0,
    ) -> PointMap:
        m = cls(voxel_m=voxel_m)
        m.integrate(rgb, depth_m, intr, T_world_camera, max_depth_m=max_depth_m)
        return m

    @classmethod
    def from_arrays(
        cls,
        points: npt.ArrayLike,
        colors: npt.ArrayLike,
        normals: npt.ArrayLike,
        radii: npt.ArrayLike,
        ids: npt.ArrayLike | None = None,
        *,
        voxel_m: float = 0.01,
        version: int = 1,
    ) -> PointMap:
        """A map of given surfels (e.g. received from the map store). Validates shapes."""
        # own writable copies: read-only buffers (np.frombuffer) would make numba compile again
        p = np.array(points, dtype=np.float32, copy=True, order="C").reshape(-1, 3)
        n = p.shape[0]
        c = np.array(colors, dtype=np.uint8, copy=True, order="C").reshape(-1, 3)
        nr = np.array(normals, dtype=np.float32, copy=True, order="C").reshape(-1, 3)
        r = np.array(radii, dtype=np.float32, copy=True, order="C").reshape(-1)
        i = np.arange(n, dtype=np.int64) if ids is None else np.array(ids, dtype=np.int64, copy=True).reshape(-1)
        for name, a in (("colors", c), ("normals", nr), ("radii", r), ("ids", i)):
            if a.shape[0] != n:
                raise ValueError(f"{name} has {a.shape[0]} rows but points has {n}")
        if not np.isfinite(p).all():
            raise ValueError("points contain non-finite values")
        m = cls(
            voxel_m=voxel_m,
            points=p,
            colors=c,
            normals=nr,
            radii=r,
            ids=i,
            weights=np.ones(n, np.float32),
            version=version,
            next_id=int(i.max()) + 1 if n else 0,
        )
        m._reindex()
        return m

    def copy(self) -> PointMap:
        m = PointMap.from_arrays(
            self.points.copy(),
            self.colors.copy(),
            self.normals.copy(),
            self.radii.copy(),
            self.ids.copy(),
            voxel_m=self.voxel_m,
            version=self.version,
        )
        m.weights = self.weights.copy()
        m.next_id = self.next_id
        return m

    def _reindex(self) -> None:
        keys = _voxel_keys(self.points, self.voxel_m)
        self._order = np.argsort(keys, kind="stable").astype(np.int64)
        self._keys_sorted = keys[self._order]

    # -- fusion ---------------------------------------------------------------------------------
    def integrate(
        self,
        rgb: U8,
        depth_m: F32,
        intr: common_pb2.CameraIntrinsics,
        T_world_camera: F64,
        *,
        max_depth_m: float = 8.0,
        weight: float = 1.0,
        color_only_weight: float | None = None,
        associate: bool = True,
        depth_sigma_k: float = 0.0025,
        smooth_depth: bool = True,
    ) -> int:
        """Fuse one RGB-D frame; returns how many new surfels it created.

        Samples are weighted by ``weight`` / z⁴ (1/σ², depth noise σ = k z²). With
        ``associate`` (default) the map is first rendered at the frame's pose and a sample whose
        depth lies within 3·√(σ(z)² + σ_surfel²) + 1.5 voxels of the surfel drawn at its pixel
        (σ = k·z², k = ``depth_sigma_k``), with a compatible normal, is averaged into that surfel — projective
        association, so noisy depth thickens nothing; the other samples make new surfels (one
        per voxel). ``smooth_depth`` first runs an edge-preserving bilateral filter over the depth
        (5 px, 8 cm range kernel; holes stay holes). ``color_only_weight`` (drone scenes whose
        depth was rendered from the map) updates the colour of the surfels it hits with that
        weight and leaves their geometry alone.
        """
        check_intrinsics(intr)
        d = check_depth(depth_m, intr)
        c = np.asarray(rgb)
        if c.shape != (intr.height, intr.width, 3) or c.dtype != np.uint8:
            raise ValueError(f"colour image must be {intr.width}x{intr.height} rgb8 uint8, got {c.shape} {c.dtype}")
        T = np.asarray(T_world_camera, dtype=np.float64)
        _check_pose(T)
        if smooth_depth:
            import cv2

            holes = d <= 0
            d = np.asarray(cv2.bilateralFilter(np.ascontiguousarray(d), 5, 0.08, 2.0), np.float32)
            d[holes] = 0.0
        pc, nc, mask = backproject(d, intr, max_depth_m=max_depth_m)
        if pc.shape[0] == 0:
            return 0
        R, t = T[:3, :3].astype(np.float32), T[:3, 3].astype(np.float32)
        pw = pc @ R.T + t
        nw = nc @ R.T
        cols = c[mask].astype(np.float32)
        z = pc[:, 2]
        cos = np.clip(-np.einsum("ij,ij->i", nc, pc) / np.linalg.norm(pc, axis=1), 0.5, 1.0)
        foot = 0.75 * z / float(min(intr.fx, intr.fy)) / cos
        rad = np.maximum(foot, 0.6 * self.voxel_m).astype(np.float32)
        # sample weight ∝ 1/σ², σ = k z²: a surfel's accumulated weight W gives its σ = k / √W
        ws = weight / np.maximum(z.astype(np.float64), 0.5) ** 4
        rest = np.ones(z.shape[0], bool)
        if associate and len(self):
            from resight.render.core import render

            v = render(self, T, intr, want={"depth", "ids"}, hole_fill=0, max_depth_m=max_depth_m * 1.5)
            ids_px = v.point_ids[mask].astype(np.int64)
            zr = v.depth_m[mask]
            hit = ids_px >= 0
            w_s = np.where(hit, self.weights[np.maximum(ids_px, 0)], 1.0).astype(np.float64)
            sig = depth_sigma_k * np.sqrt((z.astype(np.float64) ** 2) ** 2 + 1.0 / np.maximum(w_s, 1e-6))
            tau = 3.0 * sig + 1.5 * self.voxel_m
            assoc = hit & (np.abs(z - zr) < tau)
            cand = np.flatnonzero(assoc)
            assoc[cand] = np.einsum("ij,ij->i", nw[cand], self.normals[ids_px[cand]]) > 0.5
            if assoc.any():
                self._merge(ids_px[assoc], pw[assoc], nw[assoc], cols[assoc], rad[assoc], ws[assoc], color_only_weight)
            rest = ~assoc
        n_new = self._fuse(pw[rest], nw[rest], cols[rest], rad[rest], ws[rest], color_only_weight)
        self.version += 1
        return n_new

    def _merge(self, idx: I64, pw: F32, nw: F32, cols: F32, rad: F32, ws: F64, color_only_weight: float | None) -> None:
        """Weighted-average samples into the surfels ``idx`` (one row per sample)."""
        uniq, inv = np.unique(idx, return_inverse=True)
        sw = np.bincount(inv, weights=ws, minlength=uniq.size)

        def wmean(a: npt.NDArray[np.floating]) -> F64:
            return np.stack(
                [np.bincount(inv, weights=ws * a[:, k], minlength=uniq.size) / sw for k in range(a.shape[1])],
                axis=1,
            )

        wo = self.weights[uniq].astype(np.float64)[:, None]
        c_new = wmean(cols)
        if color_only_weight is not None:
            wc = np.full_like(wo, color_only_weight)
            self.colors[uniq] = np.clip(np.rint((self.colors[uniq] * wo + c_new * wc) / (wo + wc)), 0, 255).astype(
                np.uint8
            )
            return
        wn = sw[:, None]
        tot = wo + wn
        self.points[uniq] = ((self.points[uniq] * wo + wmean(pw) * wn) / tot).astype(np.float32)
        nn = self.normals[uniq] * wo + wmean(nw) * wn
        nn /= np.maximum(np.linalg.norm(nn, axis=1, keepdims=True), 1e-9)
        self.normals[uniq] = nn.astype(np.float32)
        self.colors[uniq] = np.clip(np.rint((self.colors[uniq] * wo + c_new * wn) / tot), 0, 255).astype(np.uint8)
        r_new = np.bincount(inv, weights=ws * rad, minlength=uniq.size) / sw
        self.radii[uniq] = np.minimum(self.radii[uniq], r_new.astype(np.float32))
        self.weights[uniq] = np.minimum(tot[:, 0], _MAX_WEIGHT).astype(np.float32)

    def _fuse(self, pw: F32, nw: F32, cols: F32, rad: F32, ws: F64, color_only_weight: float | None) -> int:
        """Samples into voxels: merged into a voxel's existing surfel, else a new surfel per voxel."""
        if pw.shape[0] == 0:
            return 0
        keys = _voxel_keys(pw, self.voxel_m)
        uniq, inv = np.unique(keys, return_inverse=True)
        pos = np.searchsorted(self._keys_sorted, uniq)
        pos_c = np.minimum(pos, max(self._keys_sorted.size - 1, 0))
        if self._keys_sorted.size:
            found = self._keys_sorted[pos_c] == uniq
        else:
            found = np.zeros(uniq.size, bool)
        if np.any(found):
            sample_found = found[inv]
            self._merge(
                self._order[pos_c[inv[sample_found]]],
                pw[sample_found],
                nw[sample_found],
                cols[sample_found],
                rad[sample_found],
                ws[sample_found],
                color_only_weight,
            )
        new = ~found
        n_add = int(new.sum())
        if n_add:
            sel = new[inv]
            # renumber the new voxels 0..n_add-1 in key order
            remap = np.cumsum(new) - 1
            j = remap[inv[sel]]
            wj = ws[sel]
            swj = np.bincount(j, weights=wj, minlength=n_add)

            def wmean(a: npt.NDArray[np.floating]) -> F64:
                return np.stack(
                    [np.bincount(j, weights=wj * a[sel, k], minlength=n_add) / swj for k in range(a.shape[1])],
                    axis=1,
                )

            base = len(self)
            # new surfels in Morton order of 25 cm cells: culling blocks of consecutive rows stay compact
            m_order = _morton_order(wmean(pw))
            inv_m = np.empty_like(m_order)
            inv_m[m_order] = np.arange(n_add)
            j = inv_m[j]
            swj = np.bincount(j, weights=wj, minlength=n_add)
            nn = wmean(nw)
            nn /= np.maximum(np.linalg.norm(nn, axis=1, keepdims=True), 1e-9)
            self.points = np.concatenate([self.points, wmean(pw).astype(np.float32)])
            self.normals = np.concatenate([self.normals, nn.astype(np.float32)])
            self.colors = np.concatenate([self.colors, np.clip(np.rint(wmean(cols)), 0, 255).astype(np.uint8)])
            r_new = np.bincount(j, weights=wj * rad[sel], minlength=n_add) / swj
            self.radii = np.concatenate([self.radii, r_new.astype(np.float32)])
            self.weights = np.concatenate([self.weights, np.minimum(swj, _MAX_WEIGHT).astype(np.float32)])
            self.ids = np.concatenate([self.ids, np.arange(self.next_id, self.next_id + n_add, dtype=np.int64)])
            self.next_id += n_add
            # uniq is sorted, so the new keys insert in order
            ins = pos[new]
            self._keys_sorted = np.insert(self._keys_sorted, ins, uniq[new])
            self._order = np.insert(self._order, ins, base + inv_m.astype(np.int64))
        return n_add

    # -- culling ------------------------------------------------------------------------------
    def block_boxes(self) -> tuple[F32, F32, F32]:
        """(min corner (B, 3), max corner (B, 3), largest radius (B,)) of the surfel centres of each
        block of ``BLOCK`` consecutive rows (the renderer's culling bounds), cached per ``version``."""
        n = len(self)
        if self._blocks is None or self._blocks[0] != self.version or self._blocks[1].shape[0] != -(-n // self.BLOCK):
            starts = np.arange(0, n, self.BLOCK)
            if n == 0:
                z3 = np.zeros((0, 3), np.float32)
                self._blocks = (self.version, z3, z3, np.zeros(0, np.float32))
            else:
                lo = np.ascontiguousarray(np.minimum.reduceat(self.points, starts, axis=0), np.float32)
                hi = np.ascontiguousarray(np.maximum.reduceat(self.points, starts, axis=0), np.float32)
                rmax = np.ascontiguousarray(np.maximum.reduceat(self.radii, starts), np.float32)
                self._blocks = (self.version, lo, hi, rmax)
        return self._blocks[1], self._blocks[2], self._blocks[3]

    # -- queries --------------------------------------------------------------------------------
    def bounds(self) -> tuple[F64, F64]:
        """(min corner, max corner) in metres; zeros for an empty map."""
        if len(self) == 0:
            return np.zeros(3), np.zeros(3)
        return self.points.min(axis=0).astype(np.float64), self.points.max(axis=0).astype(np.float64)

    def region(self, lo: npt.ArrayLike, hi: npt.ArrayLike) -> npt.NDArray[np.intp]:
        """Row indices of surfels inside the axis-aligned box [lo, hi]."""
        a = np.asarray(lo, np.float32).reshape(3)
        b = np.asarray(hi, np.float32).reshape(3)
        return np.flatnonzero(np.all((self.points >= a) & (self.points <= b), axis=1))


def _morton_order(p: F64, cell_m: float = 0.25) -> npt.NDArray[np.intp]:
    q = (np.floor(p / cell_m).astype(np.int64) + 512) & 1023
    code = np.zeros(p.shape[0], np.int64)
    for bit in range(10):
        for axis in range(3):
            code |= ((q[:, axis] >> bit) & 1) << (3 * bit + axis)
    return np.argsort(code, kind="stable")


def _check_pose(T: F64) -> None:
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"pose must be a finite 4x4 matrix, got shape {T.shape}")
    R = T[:3, :3]
    if abs(np.linalg.det(R) - 1.0) > 1e-3 or np.abs(R @ R.T - np.eye(3)).max() > 1e-3:
        raise ValueError("pose rotation is not orthonormal (singular or scaled pose)")
    if np.abs(T[3] - np.array([0.0, 0.0, 0.0, 1.0])).max() > 1e-9:
        raise ValueError("pose last row must be [0, 0, 0, 1]")


def world_to_camera(T_world_camera: F64) -> tuple[F64, F64]:
    """(R, t) mapping world points into the camera: X_c = R X_w + t."""
    T = inv_T(np.asarray(T_world_camera, dtype=np.float64))
    return np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3])


def focal_footprint_m(z_m: float, intr: common_pb2.CameraIntrinsics) -> float:
    """Size of one pixel at depth z, metres."""
    return z_m / math.sqrt(intr.fx * intr.fy)
