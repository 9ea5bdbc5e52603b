"""Pre-flight scene generation and matching (paper IV.A, Fig. 10 vs 11): pure, no I/O.

The drone sits on the rover's deck. We render the rover's reconstruction with the drone camera's
intrinsics where it is expected to sit ("scene generation"), match SIFT between the drone's real
image and the generated one, keep the matches whose coordinate error lies within 2σ (with equal
field of view and nearly equal pose, a right match barely moves between the two images), lift the
generated image's keypoints to 3-D through the rendered depth, and search the pose offset around
that seat by brute force: every candidate pose on a grid re-projects the 3-D points, and the one
whose re-projections land closest to the drone's keypoints wins (coarse grid, then a finer one
around the best). The scene is then generated again at the winner (Fig. 11: the matches now name
the same pixel) and the search polished on its points. The winner is the seat estimate; its rendered
depth and the 3-D points are what the drone takes off with.

Where the drone is expected is the caller's: the nominal seat for a drone put on the deck by hand,
where it touched down for one that landed there. When that scene gives too few matches or the search
explains too few of them (the drone sits farther off than the search reaches), the same steps run
from each of the caller's fallback seats (a spread over the deck) and the scene with the most 2σ
matches is searched instead.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt
from resight import camera_model, geometry
from resight.render import PointMap, render
from resight.v1 import common_pb2

F64 = npt.NDArray[np.float64]
F32 = npt.NDArray[np.float32]
U8 = npt.NDArray[np.uint8]


@dataclass(frozen=True)
class MatchStats:
    matches: int  # SIFT matches passing Lowe's ratio test
    inliers: int  # of those, usable as the same pixel: coordinate error ≤ COORD_TOL_PX (IV.A)
    epipolar_inliers: int  # of those, consistent with one epipolar geometry (fundamental-matrix RANSAC)


# A match whose two ends lie within this many pixels of each other names the same scene point in
# both images, so the generated image's depth there is the drone pixel's 3-D point (IV.A). Without
# scene generation the field of view and the pose differ and coordinates are not comparable (Fig. 10).
COORD_TOL_PX = 4.0


def stats(pa: F32, pb: F32) -> MatchStats:
    coord = int(np.count_nonzero(np.linalg.norm(pa - pb, axis=1) <= COORD_TOL_PX)) if len(pa) else 0
    return MatchStats(len(pa), coord, epipolar_inliers(pa, pb))


@dataclass(frozen=True)
class PreflightResult:
    ok: bool
    reason: str
    T_world_body: F64  # seat estimate
    offset_m: F64  # estimate − nominal, world frame
    offset_yaw_rad: float
    generated: MatchStats  # drone image vs the scene generated at the estimate (the nominal seat on a failure)
    kept_2sigma: int  # matches kept by the 2σ coordinate-error rule (of the scene the points come from)
    score_px: float  # median re-projection error of the winner
    points_world: F64  # the 3-D points handed to the drone (N, 3)
    depth_m: F32  # rendered depth at the estimate (drone camera, full size)
    candidates: int  # poses tried by the offset search
    inliers: int = 0  # of the points, how many the estimate re-projects within TOL_PX of their drone keypoint
    seats_tried: int = 1  # scenes generated to choose where to search from (1: the nominal seat only)
    seat_index: int = 0  # where the search started: 0 the nominal seat, i > 0 the i-th fallback seat


# SIFT's contrast threshold (OpenCV's default 0.04 is tuned for photographs): the rendered scene and the
# drone's indoor image are soft, and at 0.04 only about ten of their matches name the same pixel at the
# true seat; at 0.01 some two hundred do (lock-step, seeds 0 and 2, the seat and across the deck).
CONTRAST = 0.01
# Lowe's ratio test at his own value (0.8: most wrong matches go, few right ones): the 2σ rule and the
# offset search's inlier count are what reject the wrong matches that pass it.
RATIO = 0.75
# re-projection error (px) within which a 3-D point counts as explained by a candidate seat
TOL_PX = 3.0
# A scene is trusted as the place to search from when the search's winner explains at least this share
# of its 3-D points; a seat beyond the search's reach leaves most of them unexplained.
TRUSTED_SHARE = 0.5


_SIFT = None


def sift() -> cv2.SIFT:
    global _SIFT  # noqa: PLW0603 - one detector object; cv2 objects are not picklable per call
    if _SIFT is None:
        _SIFT = cv2.SIFT_create(nfeatures=2500, contrastThreshold=CONTRAST)  # type: ignore[attr-defined]
    return _SIFT  # type: ignore[no-any-return]


def gray(rgb: U8) -> U8:
    return np.asarray(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), dtype=np.uint8) if rgb.ndim == 3 else rgb


@dataclass(frozen=True)
class Features:
    """SIFT keypoints (N, 2, pixels) and their descriptors (N, 128; None without any) of one image."""

    uv: F32
    descriptors: F32 | None


def features(img: U8, mask: npt.NDArray[np.uint8] | None = None) -> Features:
    kp, des = sift().detectAndCompute(gray(img), mask)
    uv = np.array([k.pt for k in kp], np.float32).reshape(-1, 2)
    return Features(uv, None if des is None else np.asarray(des, np.float32))


def match(a: Features, b: Features, ratio: float = RATIO) -> tuple[F32, F32]:
    """Matched pixel coordinates (N, 2) in a and b after the ratio test."""
    empty = np.zeros((0, 2), np.float32)
    if a.descriptors is None or b.descriptors is None or len(a.uv) < 2 or len(b.uv) < 2:
        return empty, empty.copy()
    pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(a.descriptors, b.descriptors, k=2)
    good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < ratio * p[1].distance]
    ia = np.array([m.queryIdx for m in good], np.int64)
    ib = np.array([m.trainIdx for m in good], np.int64)
    return a.uv[ia].reshape(-1, 2), b.uv[ib].reshape(-1, 2)


def match_sift(
    img_a: U8, img_b: U8, mask_b: npt.NDArray[np.uint8] | None = None, ratio: float = RATIO
) -> tuple[F32, F32]:
    """Matched pixel coordinates (N, 2) in a and b after the ratio test."""
    return match(features(img_a), features(img_b, mask_b), ratio)


def epipolar_inliers(pa: F32, pb: F32, threshold_px: float = 1.5) -> int:
    if len(pa) < 8:
        return 0
    _, mask = cv2.findFundamentalMat(pa, pb, cv2.FM_RANSAC, threshold_px, 0.999)
    return int(mask.sum()) if mask is not None else 0


def two_sigma(pa: F32, pb: F32) -> npt.NDArray[np.bool_]:
    """Matches whose coordinate error (displacement from the median) lies within 2σ."""
    if len(pa) == 0:
        return np.zeros(0, bool)
    disp = (pa - pb).astype(np.float64)
    err = np.linalg.norm(disp - np.median(disp, axis=0), axis=1)
    keep = err <= err.mean() + 2.0 * err.std()
    # a second pass on the kept set: the first σ is inflated by the outliers themselves
    if keep.sum() > 8:
        e2 = err[keep]
        keep &= err <= e2.mean() + 2.0 * e2.std()
    return np.asarray(keep, dtype=bool)


def _project(X: F64, K: F64, T_world_camera: F64) -> tuple[F64, F64]:
    T_cw = geometry.inv_T(T_world_camera)
    Xc = X @ T_cw[:3, :3].T + T_cw[:3, 3]
    z = Xc[:, 2]
    uv = (Xc[:, :2] / np.maximum(z, 1e-6)[:, None]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    return uv, z


def _candidate(T_nominal: F64, d: F64) -> F64:
    """The nominal body pose shifted by (dx, dy) in the world and turned by dyaw about its own centre."""
    T = T_nominal.copy()
    T[:3, :3] = geometry.rot_z(float(d[2])) @ T[:3, :3]
    T[:3, 3] += (d[0], d[1], 0.0)
    return T


def _scores(
    X: F64,
    uv_drone: F64,
    K: F64,
    T_world_body_nominal: F64,
    T_body_camera: F64,
    xy: F64,
    yaws: F64,
    tol_px: float,
) -> tuple[npt.NDArray[np.int64], F64]:
    """For every candidate offset (dx, dy) in ``xy`` (P, 2) × dyaw in ``yaws`` (Y,): how many of the 3-D
    points re-project within ``tol_px`` of their drone keypoints, and their mean error (both (Y, P);
    -1 points for a candidate that sees fewer than half of them in front of its camera)."""
    R_nom, t_nom = T_world_body_nominal[:3, :3], T_world_body_nominal[:3, 3]
    R_bc, t_bc = T_body_camera[:3, :3], T_body_camera[:3, 3]
    n_out = np.empty((len(yaws), len(xy)), np.int64)
    e_out = np.empty((len(yaws), len(xy)))
    for i, a in enumerate(yaws):
        R_wb = geometry.rot_z(float(a)) @ R_nom
        R_wc = R_wb @ R_bc  # candidate camera: R_wc, t_wc = t_nom + (dx, dy, 0) + R_wb t_bc
        t_wc = t_nom + R_wb @ t_bc + np.column_stack([xy, np.zeros(len(xy))])
        Xc = (X @ R_wc)[None, :, :] - (t_wc @ R_wc)[:, None, :]  # Xc = R_wcᵀ (X − t_wc), (P, N, 3)
        z = Xc[..., 2]
        front = z > 0.05
        zs = np.maximum(z, 1e-6)
        du = Xc[..., 0] / zs * K[0, 0] + K[0, 2] - uv_drone[None, :, 0]
        dv = Xc[..., 1] / zs * K[1, 1] + K[1, 2] - uv_drone[None, :, 1]
        err = np.hypot(du, dv)
        good = (err <= tol_px) & front
        n = good.sum(axis=1)
        e_out[i] = np.where(good, err, 0.0).sum(axis=1) / np.maximum(n, 1)
        n_out[i] = np.where(front.sum(axis=1) >= X.shape[0] // 2, n, -1)
    return n_out, e_out


def offset_search(
    X: F64,
    uv_drone: F64,
    K: F64,
    T_world_body_nominal: F64,
    T_body_camera: F64,
    *,
    span_m: float = 0.12,
    span_rad: float = math.radians(10.0),
    step_m: float = 0.01,
    step_rad: float = math.radians(1.0),
    levels: int = 3,
    tol_px: float = TOL_PX,
    coarse_tol_px: float = 2.0 * TOL_PX,
    seeds: int = 12,
) -> tuple[F64, float, int]:
    """Brute-force search of the seat offset (dx, dy, dyaw) around the nominal seat.

    The drone sits on the deck, so its height, roll and pitch are the deck's; what a hand placement or
    a landing leaves open is where on the deck and which way it points. Every candidate re-projects the
    matched 3-D points; its score is how many land within the tolerance of their drone keypoints (robust
    to wrong matches), ties broken by their mean error. The first level tries every offset within
    ±``span_m`` × ±``span_rad`` at ``step_m`` / ``step_rad`` (wide enough for anywhere on the deck from
    its centre; the tolerance ``coarse_tol_px``, what half a step moves a near point); up to ``seeds``
    distinct good ones (more than 1.5 steps apart) are each refined by the further levels, ±4 steps of
    half, then a quarter of the previous step round the best so far at ``tol_px``, and the best refined
    one wins. Returns the best body pose, the median re-projection error of its inliers (px) and the
    number of candidates.
    """
    nx = max(1, round(span_m / step_m))
    na = max(1, round(span_rad / step_rad))
    ax = np.arange(-nx, nx + 1) * step_m
    xy = np.array(list(itertools.product(ax, ax)), np.float64)
    yaws: F64 = np.asarray(np.arange(-na, na + 1) * step_rad, np.float64)
    n, e = _scores(X, uv_drone, K, T_world_body_nominal, T_body_camera, xy, yaws, coarse_tol_px)
    tried = n.size
    scale = 1.01 * max(tol_px, coarse_tol_px)
    key = n - e / scale  # more inliers first, then the smaller mean error
    # Far points cannot tell a sideways offset from a turn: the coarse scores lie on a ridge, and only the
    # near points (resolved at the finer steps) say where on it the seat is. Every distinct good start on
    # the coarse grid is refined, the best after refinement wins.
    starts: list[F64] = []
    for flat in np.argsort(key, axis=None)[::-1]:
        i, j = np.unravel_index(int(flat), key.shape)
        c = np.array([xy[j, 0], xy[j, 1], yaws[i]])
        if all(np.abs(c[:2] - q[:2]).max() > 1.5 * step_m or abs(c[2] - q[2]) > 1.5 * step_rad for q in starts):
            starts.append(c)
        if len(starts) == seeds or key.flat[flat] < 0.5 * key.max():
            break
    fine = np.arange(-4, 5, dtype=np.float64)
    grid = np.array(list(itertools.product(fine, fine)), np.float64)
    best_key, centre = -math.inf, starts[0] if starts else np.zeros(3)
    for start in starts:
        c, step = start, np.array([step_m, step_m, step_rad])
        k_here = -math.inf
        for level in range(1, levels):
            step = step / (2.0 if level == 1 else 4.0)
            xy_l = c[:2] + grid * step[:2]
            yaws_l = np.asarray(c[2] + fine * step[2], np.float64)
            n, e = _scores(X, uv_drone, K, T_world_body_nominal, T_body_camera, xy_l, yaws_l, tol_px)
            tried += n.size
            k = n - e / scale
            i, j = np.unravel_index(int(np.argmax(k)), k.shape)
            c, k_here = np.array([xy_l[j, 0], xy_l[j, 1], yaws_l[i]]), float(k[i, j])
        if k_here > best_key:
            best_key, centre = k_here, c
    T = _candidate(T_world_body_nominal, centre)
    T = _refine(X, uv_drone, K, T, T_body_camera, tol_px)
    uv, _ = _project(X, K, T @ T_body_camera)
    err = np.linalg.norm(uv - uv_drone, axis=1)
    inl = err[err <= tol_px]
    return T, float(np.median(inl)) if len(inl) else math.inf, tried


def _refine(X: F64, uv: F64, K: F64, T_world_body: F64, T_body_camera: F64, tol_px: float) -> F64:
    """Polish the grid's winner by minimising the re-projection error of its inliers (eq. 3's
    criterion, Levenberg-Marquardt), then keep only the seat's free part: (x, y, yaw)."""
    uv0, _ = _project(X, K, T_world_body @ T_body_camera)
    good = np.linalg.norm(uv0 - uv, axis=1) <= tol_px
    if good.sum() < 8:
        return T_world_body
    T_cw = geometry.inv_T(T_world_body @ T_body_camera)
    rvec, _ = cv2.Rodrigues(T_cw[:3, :3])
    ok, rvec, tvec = cv2.solvePnP(
        X[good], uv[good], K, None, rvec, T_cw[:3, 3].copy(), useExtrinsicGuess=True, flags=cv2.SOLVEPNP_ITERATIVE
    )
    if not ok:
        return T_world_body
    R, _ = cv2.Rodrigues(rvec)
    T_wb = geometry.inv_T(geometry.make_T(np.asarray(R, dtype=np.float64), tvec.reshape(3))) @ geometry.inv_T(
        T_body_camera
    )
    d = np.array(
        [
            T_wb[0, 3] - T_world_body[0, 3],
            T_wb[1, 3] - T_world_body[1, 3],
            geometry.wrap_angle(geometry.yaw_of(T_wb) - geometry.yaw_of(T_world_body)),
        ]
    )
    T_new = _candidate(T_world_body, d)

    def score(T: F64) -> tuple[int, float]:
        e = np.linalg.norm(_project(X, K, T @ T_body_camera)[0] - uv, axis=1)
        g = e <= tol_px
        return int(g.sum()), -float(e[g].mean()) if g.any() else -math.inf

    # keep the polish only when it explains at least as many matches, better
    return T_new if np.hypot(d[0], d[1]) < 0.06 and score(T_new) >= score(T_world_body) else T_world_body


def occluded(
    edges_world: Sequence[F64], K: F64, T_world_camera: F64, width: int, height: int, near_m: float = 0.01
) -> npt.NDArray[np.bool_]:
    """The pixels (H, W) below the projection of each top edge ((2, 3) world points) of what the drone
    sits on: its own rover's deck and guards, which the rover's reconstruction never holds (the rover
    does not see itself), so they are not in the generated scene. An edge is clipped to ``near_m`` in
    front of the camera; one wholly behind it hides nothing."""
    mask = np.zeros((height, width), np.uint8)
    T_cw = geometry.inv_T(T_world_camera)
    big = 8.0 * max(width, height)
    for edge in edges_world:
        P = np.asarray(edge, np.float64) @ T_cw[:3, :3].T + T_cw[:3, 3]
        a, b = P[0], P[1]
        if a[2] < near_m and b[2] < near_m:
            continue
        if a[2] < near_m or b[2] < near_m:  # clip the end behind the camera to the near plane
            s = (near_m - a[2]) / (b[2] - a[2])
            c = a + s * (b - a)
            a, b = (c, b) if a[2] < near_m else (a, c)
        uv = np.array([[K[0, 0] * q[0] / q[2] + K[0, 2], K[1, 1] * q[1] / q[2] + K[1, 2]] for q in (a, b)])
        uv = np.clip(uv, -big, big)
        poly = np.array([uv[0], uv[1], [uv[1, 0], big], [uv[0, 0], big]])
        cv2.fillPoly(mask, [np.round(poly).astype(np.int32)], 1)
    return mask.astype(bool)


def _visible(f: Features, hidden: npt.NDArray[np.bool_]) -> Features:
    """The features outside ``hidden`` (H, W)."""
    if not hidden.any() or len(f.uv) == 0:
        return f
    h, w = hidden.shape
    ui = np.clip(np.round(f.uv[:, 0]).astype(int), 0, w - 1)
    vi = np.clip(np.round(f.uv[:, 1]).astype(int), 0, h - 1)
    keep = ~hidden[vi, ui]
    return Features(f.uv[keep], None if f.descriptors is None else f.descriptors[keep])


@dataclass(frozen=True)
class Scene:
    """One scene generation at a seat (IV.A): the drone's matches with it that the 2σ rule keeps, the
    generated image's keypoints lifted to 3-D through the rendered depth."""

    T_world_body: F64  # where the scene was generated
    generated: MatchStats
    kept_2sigma: int
    points_world: F64  # (N, 3)
    uv_drone: F64  # (N, 2): each point's keypoint in the drone's image
    depth_m: F32


def generate(
    drone: Features,
    pmap: PointMap,
    T_world_body: F64,
    T_body_camera: F64,
    intr: common_pb2.CameraIntrinsics,
    edges_world: Sequence[F64] = (),
) -> Scene:
    """Scene generation at ``T_world_body``, SIFT against the drone's features, the 2σ rule, the lift.
    Where the drone's own rover hides the scene (:func:`occluded`, from ``edges_world``), neither image's
    features are matched."""
    K = geometry.K_of(intr)
    T_wc = T_world_body @ T_body_camera
    view = render(pmap, T_wc, intr)
    hidden = occluded(edges_world, K, T_wc, int(intr.width), int(intr.height))
    mask = ((view.depth_m > 0) & ~hidden).astype(np.uint8) * 255
    pa, pb = match(_visible(drone, hidden), features(view.color, mask))
    keep = two_sigma(pa, pb)
    pa_k, pb_k = pa[keep], pb[keep]
    ui = np.clip(np.round(pb_k[:, 0]).astype(int), 0, intr.width - 1)
    vi = np.clip(np.round(pb_k[:, 1]).astype(int), 0, intr.height - 1)
    z = view.depth_m[vi, ui].astype(np.float64)
    ok = z > 0
    rays = np.stack([(pb_k[:, 0] - K[0, 2]) / K[0, 0], (pb_k[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(pb_k))], 1)
    Xc = rays[ok] * z[ok, None]
    X = Xc @ T_wc[:3, :3].T + T_wc[:3, 3]
    return Scene(T_world_body, stats(pa, pb), int(keep.sum()), X, pa_k[ok].astype(np.float64), view.depth_m)


def explained(scene: Scene, K: F64, T_world_body: F64, T_body_camera: F64, tol_px: float = TOL_PX) -> int:
    """How many of the scene's 3-D points re-project within ``tol_px`` of their drone keypoint."""
    uv, _ = _project(scene.points_world, K, T_world_body @ T_body_camera)
    return int(np.count_nonzero(np.linalg.norm(uv - scene.uv_drone, axis=1) <= tol_px))


@dataclass(frozen=True)
class _Fix:
    T_world_body: F64
    score_px: float
    inliers: int
    tried: int
    points: Scene  # whose 3-D points go to the drone
    final: Scene  # generated at the estimate


def _search(
    drone: Features,
    pmap: PointMap,
    scene: Scene,
    K: F64,
    T_body_camera: F64,
    intr: common_pb2.CameraIntrinsics,
    span_m: float,
    span_rad: float,
    edges: Sequence[F64],
) -> _Fix:
    """The offset search around the seat ``scene`` was generated at, then scene generation again at the
    winner (Fig. 11); while the new scene holds more 3-D points than the one searched (it was generated
    nearer the drone), the search again on its points round the winner (at most twice more)."""
    searched = scene
    T, score, tried = offset_search(
        scene.points_world, scene.uv_drone, K, scene.T_world_body, T_body_camera, span_m=span_m, span_rad=span_rad
    )
    final = generate(drone, pmap, T, T_body_camera, intr, edges)
    for _ in range(2):
        if len(final.points_world) <= len(searched.points_world):
            break
        searched = final
        T, score, t = offset_search(
            final.points_world, final.uv_drone, K, T, T_body_camera, span_m=span_m, span_rad=span_rad
        )
        tried += t
        final = generate(drone, pmap, T, T_body_camera, intr, edges)
    return _Fix(T, score, explained(searched, K, T, T_body_camera), tried, searched, final)


def rectified(drone_rgb: U8, intr: common_pb2.CameraIntrinsics) -> tuple[U8, common_pb2.CameraIntrinsics]:
    """The drone's frame mapped onto the pinhole of its camera (same fx, fy, cx, cy) when the lens
    distorts (``intr.distortion``), with the pinhole's intrinsics: the rendered scene it is matched to and
    the offset search's projection are a pinhole's. The image is undistorted once (the pre-flight runs
    once; SIFT then matches like with like); a pinhole's frame passes as it is."""
    if not camera_model.is_distorted(intr):
        return drone_rgb, intr
    u = camera_model.Undistorter(intr)
    return u.image(drone_rgb), u.pinhole


def preflight(
    drone_rgb: U8,
    pmap: PointMap,
    T_world_body_nominal: F64,
    T_body_camera: F64,
    intr: common_pb2.CameraIntrinsics,
    *,
    min_points: int = 30,
    fallback_seats: Sequence[F64] = (),
    span_m: float = 0.12,
    span_rad: float = math.radians(10.0),
    deck_edges: Sequence[F64] = (),
) -> PreflightResult:
    """Scene generation at the nominal seat, SIFT, the 2σ rule and the pose-offset search (±``span_m``,
    ±``span_rad``). When that is not trusted (fewer than ``min_points`` 3-D points, or the winner explains
    fewer than ``TRUSTED_SHARE`` of them), the same from the ``fallback_seats`` scene with the most 2σ
    matches. It fails unless the winner re-projects ``min_points`` of its 3-D points within ``TOL_PX`` of
    their drone keypoints. ``deck_edges``: the top edges of the deck's guards (world, (2, 3) each), what the drone sees
    of its own rover is not matched (:func:`occluded`). ``offset_m`` / ``offset_yaw_rad`` are the
    estimate's, relative to the nominal seat."""
    drone_rgb, intr = rectified(drone_rgb, intr)
    K = geometry.K_of(intr)
    drone = features(drone_rgb)
    first = generate(drone, pmap, T_world_body_nominal, T_body_camera, intr, deck_edges)

    def enough(s: Scene) -> bool:
        return len(s.points_world) >= min_points

    def trusted(f: _Fix | None) -> bool:
        return f is not None and f.inliers >= max(min_points // 2, TRUSTED_SHARE * len(f.points.points_world))

    fix = _search(drone, pmap, first, K, T_body_camera, intr, span_m, span_rad, deck_edges) if enough(first) else None
    index, seats, best_n = 0, 1, len(first.points_world)
    if not trusted(fix) and fallback_seats:
        scenes = [generate(drone, pmap, T, T_body_camera, intr, deck_edges) for T in fallback_seats]
        seats += len(scenes)
        i = int(np.argmax([len(s.points_world) for s in scenes]))
        best_n = max(best_n, len(scenes[i].points_world))
        if enough(scenes[i]):
            alt = _search(drone, pmap, scenes[i], K, T_body_camera, intr, span_m, span_rad, deck_edges)
            if fix is None or alt.inliers > fix.inliers:
                fix, index = alt, i + 1
    if fix is None or fix.inliers < min_points:
        tried_where = f" (best of {seats} seats over the deck)" if seats > 1 else ""
        why = (
            f"only {best_n} matched 3-D points (need {min_points}){tried_where}"
            if fix is None
            # no seat within reach re-projects enough of them: the drone is not where it was looked for
            else f"the seat search explains only {fix.inliers} of {len(fix.points.points_world)} matched 3-D "
            f"points within {TOL_PX:g} px (need {min_points}){tried_where}"
        )
        return PreflightResult(
            False,
            why,
            T_world_body_nominal,
            np.zeros(3),
            0.0,
            first.generated,
            first.kept_2sigma,
            math.inf,
            np.zeros((0, 3)),
            first.depth_m,
            0,
            0,
            seats,
            0,
        )
    T_est = fix.T_world_body
    off = T_est[:3, 3] - T_world_body_nominal[:3, 3]
    off_yaw = geometry.wrap_angle(geometry.yaw_of(T_est) - geometry.yaw_of(T_world_body_nominal))
    gen = fix.final.generated
    n = len(fix.points.points_world)
    where = (
        ""
        if index == 0
        else f", searched from fallback seat {index} of {seats - 1} (the nominal gave {len(first.points_world)} points)"
    )
    reason = (
        f"{gen.matches} SIFT matches, {fix.points.kept_2sigma} within 2σ, {n} 3-D points, seat offset "
        f"({off[0] * 100:.1f}, {off[1] * 100:.1f}, {off[2] * 100:.1f}) cm / {math.degrees(off_yaw):.1f}°, "
        f"median re-projection {fix.score_px:.2f} px over {fix.tried} candidate poses{where}"
    )
    return PreflightResult(
        True,
        reason,
        T_est,
        off,
        off_yaw,
        gen,
        fix.points.kept_2sigma,
        fix.score_px,
        fix.points.points_world,
        fix.final.depth_m,
        fix.tried,
        fix.inliers,
        seats,
        index,
    )


def raw_view_stats(drone_rgb: U8, rover_rgb: U8) -> MatchStats:
    """Fig. 10: the drone image against the rover's own camera image, no scene generation."""
    pa, pb = match_sift(drone_rgb, rover_rgb)
    return stats(pa, pb)
