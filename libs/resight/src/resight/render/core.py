"""Rendering a :class:`PointMap` from a pose: colour, depth and per-pixel surfel index."""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import ModuleType

import numpy as np
import numpy.typing as npt

from resight.geometry import check_intrinsics
from resight.render.pointmap import F64, PointMap, _check_pose, world_to_camera
from resight.v1 import common_pb2

ALL = frozenset({"color", "depth", "ids"})


@dataclass
class View:
    """One rendered view.

    ``color``: H x W x 3 uint8 rgb (black where nothing was rendered); ``depth_m``: H x W float32
    metres along the optical axis (z), 0 = nothing; ``point_ids``: H x W int32 row index into the
    map's arrays (``map.points[i]``, ``map.ids[i]``), -1 = nothing; ``valid_ratio``: fraction of
    pixels with depth; ``map_version``: the map version it was rendered from; ``source``: "local"
    or "remote" (see :mod:`resight.render.client`); ``stats`` (local renders): blocks and surfels
    culled, surfels drawn, pixels tested.
    """

    color: npt.NDArray[np.uint8]
    depth_m: npt.NDArray[np.float32]
    point_ids: npt.NDArray[np.int32]
    valid_ratio: float
    T_world_camera: F64
    map_version: int
    source: str = "local"  # "local" (this process) or "remote" (the renderer service)
    stats: dict[str, int] = field(default_factory=dict)  # local renders: what culling skipped, what was drawn


def render(
    pmap: PointMap,
    T_world_camera: F64,
    intr: common_pb2.CameraIntrinsics,
    *,
    want: frozenset[str] | set[str] = ALL,
    near_m: float = 0.05,
    max_depth_m: float = 20.0,
    max_splat_px: float = 12.0,
    dilate_px: float = 0.6,
    hole_fill: int = 2,
    threads: int | None = None,
    cull: bool = True,
) -> View:
    """Render ``pmap`` seen by a pinhole camera at ``T_world_camera`` (OpenCV camera, camera→world).

    Occlusion-correct (per-pixel z-test against each surfel's plane); each surfel is drawn as a
    disc of its radius projected at its depth (at most ``max_splat_px`` pixels), then holes whose
    (2·hole_fill+1)² neighbourhood is at least 60 % covered take the nearest neighbour's surfel
    (``hole_fill=0`` turns that off). ``want`` picks outputs: "color", "depth", "ids" (depth and
    ids are always computed; leaving out "color" skips the colour image, which is then all zeros).
    ``threads``: how many threads draw (None = numba's setting, ``NUMBA_NUM_THREADS``); the picture
    is the same on any number. ``cull=False`` draws every surfel of the map, without frustum and
    occlusion culling: the reference the culled picture equals pixel for pixel (slower, for tests).
    Raises ValueError on absurd intrinsics, a non-rigid pose or a bad option.
    """
    check_intrinsics(intr)
    T = np.asarray(T_world_camera, dtype=np.float64)
    _check_pose(T)
    unknown = set(want) - ALL
    if unknown:
        raise ValueError(f"unknown render outputs {sorted(unknown)} (choose from {sorted(ALL)})")
    if not (0 < near_m < max_depth_m):
        raise ValueError(f"need 0 < near_m < max_depth_m (got {near_m}, {max_depth_m})")
    if threads is not None and threads < 1:
        raise ValueError(f"threads must be at least 1 (got {threads})")
    R, t = world_to_camera(T)
    if len(pmap) and not (pmap.points.flags.writeable and pmap.normals.flags.writeable and pmap.radii.flags.writeable):
        raise ValueError("map arrays must be writable (build maps with PointMap.from_arrays, which copies)")
    k = _kernels()
    before = k.threads()
    nthreads = min(threads, k.max_threads()) if threads is not None else before
    if len(pmap) < 4096:
        nthreads = 1  # not worth a second thread
    k.set_threads(nthreads)
    try:
        return _render(
            pmap, T, R, t, intr, k, nthreads, want, near_m, max_depth_m, max_splat_px, dilate_px, hole_fill, cull
        )
    finally:
        k.set_threads(before)


def _render(
    pmap: PointMap,
    T: F64,
    R: F64,
    t: F64,
    intr: common_pb2.CameraIntrinsics,
    k: ModuleType,
    nthreads: int,
    want: frozenset[str] | set[str],
    near_m: float,
    max_depth_m: float,
    max_splat_px: float,
    dilate_px: float,
    hole_fill: int,
    cull: bool,
) -> View:
    h, w = int(intr.height), int(intr.width)
    fx, fy, cx, cy = float(intr.fx), float(intr.fy), float(intr.cx), float(intr.cy)
    zkeys = np.zeros((nthreads, h, w), np.uint64)  # per pixel (inverse depth bits << 32) | surfel row, 0 = empty
    stats = np.zeros((nthreads, 4), np.int64)
    if len(pmap):
        lo, hi, rmax = pmap.block_boxes()
        rects = np.zeros((lo.shape[0], 4), np.int64)
        izmax = np.zeros(lo.shape[0])
        visible = k._blocks(lo, hi, rmax, R, t, fx, fy, cx, cy, near_m, max_depth_m, max_splat_px, w, h, rects, izmax)
        order = np.argsort(-izmax, kind="stable")  # nearest first; the unseen blocks (0) last
        if cull:
            order = order[visible[order]]
            rounds = _rounds(order.size)
        else:  # every block, whole image, one round: the same order, nothing skipped
            rects[:] = (0, w - 1, 0, h - 1)
            rounds = np.array([order.size], np.int64)
        tiles = np.zeros((nthreads, -(-h // k.TILE), -(-w // k.TILE)), np.uint64)
        k._splat(
            pmap.points,
            pmap.normals,
            pmap.radii,
            R,
            t,
            fx,
            fy,
            cx,
            cy,
            near_m,
            max_depth_m,
            max_splat_px,
            dilate_px,
            order,
            rects,
            izmax,
            pmap.BLOCK,
            rounds,
            cull,
            zkeys,
            tiles,
            stats,
        )
        if nthreads > 1:
            k._merge(zkeys)
    zkey = zkeys[0]
    depth = np.empty((h, w), np.float32)
    ids = np.empty((h, w), np.int32)
    want_color = "color" in want
    color = np.empty((h, w, 3), np.uint8) if want_color else np.zeros((h, w, 3), np.uint8)
    min_nbh = int(np.ceil(0.6 * (2 * hole_fill + 1) ** 2))
    cover = np.empty((h, w), np.int32) if hole_fill > 0 else np.zeros((1, 1), np.int32)
    if hole_fill > 0:
        k._cover(zkey, hole_fill, np.empty((h, w), np.int32), cover)
    valid = k._fill(
        pmap.points,
        pmap.normals,
        pmap.radii,
        pmap.colors,
        R,
        t,
        fx,
        fy,
        cx,
        cy,
        zkey,
        cover,
        hole_fill,
        min_nbh,
        depth,
        ids,
        color,
        want_color,
    )
    s = stats.sum(axis=0)
    return View(
        color=color,
        depth_m=depth,
        point_ids=ids,
        valid_ratio=valid / float(h * w),
        T_world_camera=T,
        map_version=pmap.version,
        stats={
            "blocks_culled": int(s[0]),
            "surfels_culled": int(s[1]),
            "surfels_drawn": int(s[2]),
            "pixels_tested": int(s[3]),
        },
    )


# where the drawing rounds end, as fractions of the visible blocks (nearest first): the hierarchical z
# is built once, from the nearest quarter. On the bench's room (1.16 M surfels, 640 x 480) occlusion
# culling skips ~9 % of the surfels and costs about what it saves (more rounds cost more than they
# skip there); behind clutter it pays
ROUNDS = (0.25, 1.0)


def _rounds(nblocks: int) -> npt.NDArray[np.int64]:
    """Where in the nearest-first block order each drawing round ends (the hierarchical z is
    rebuilt between rounds, so later rounds skip what the nearer blocks already hide)."""
    if nblocks == 0:
        return np.zeros(1, np.int64)
    ends = np.ceil(np.array(ROUNDS) * nblocks).astype(np.int64)
    return np.unique(np.clip(ends, 1, nblocks))


def _kernels() -> ModuleType:
    """The numba kernels, imported at the first render (numba's import alone takes ~0.6 s: a service
    that imports the renderer library without rendering yet does not pay it; :func:`warmup` does)."""
    return importlib.import_module("resight.render._splat")


def render_batch(
    pmap: PointMap,
    poses: Sequence[F64] | npt.NDArray[np.float64],
    intr: common_pb2.CameraIntrinsics,
    **kwargs: object,
) -> list[View]:
    """:func:`render` for many candidate poses (same map, same intrinsics, same options)."""
    return [render(pmap, T, intr, **kwargs) for T in poses]  # type: ignore[arg-type]


def warmup() -> None:
    """Compile (or load from the on-disk cache) the numba kernels with a tiny render."""
    from resight.geometry import intrinsics

    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (64, 3)).astype(np.float32)
    pts[:, 2] += 3.0
    m = PointMap.from_arrays(pts, np.full((64, 3), 128), np.tile([0.0, 0.0, -1.0], (64, 1)), np.full(64, 0.02))
    render(m, np.eye(4), intrinsics(32, 24, 30.0, 30.0, 15.5, 11.5))
    _kernels()._merge(np.zeros((2, 1, 1), np.uint64))  # a map this small renders on one thread


def lift(
    view: View, intr: common_pb2.CameraIntrinsics, uv: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """World 3-D points behind (sub-)pixels ``uv`` (N, 2) of a rendered view, and which have depth.

    The ray through the exact sub-pixel position is scaled by the rendered depth of the pixel it
    falls in (nearest pixel), so a feature found in a rendered image carries its 3-D point.
    """
    q = np.asarray(uv, np.float64).reshape(-1, 2)
    ui = np.clip(np.rint(q[:, 0]).astype(np.int64), 0, intr.width - 1)
    vi = np.clip(np.rint(q[:, 1]).astype(np.int64), 0, intr.height - 1)
    z = view.depth_m[vi, ui].astype(np.float64)
    ok = z > 0
    pc = np.stack([(q[:, 0] - intr.cx) / intr.fx * z, (q[:, 1] - intr.cy) / intr.fy * z, z], axis=1)
    T = view.T_world_camera
    return pc @ T[:3, :3].T + T[:3, 3], ok
