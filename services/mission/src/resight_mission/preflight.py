"""Pre-flight scene generation and matching (paper IV.A, Fig. 10 vs 11): pure, no I/O.

The drone sits on the rover's deck at its nominal seat. We render the rover's reconstruction with
the drone camera's intrinsics at that seat ("scene generation"), match SIFT between the drone's real
image and the generated one, keep the matches whose coordinate error lies within 2σ (with equal
field of view and nearly equal pose, a right match barely moves between the two images), lift the
generated image's keypoints to 3-D through the rendered depth, and search the pose offset around
the nominal seat by brute force: every candidate pose on a grid re-projects the 3-D points, and the
one whose re-projections land closest to the drone's keypoints wins (coarse grid, then a finer one
around the best). The winner is the seat estimate; its rendered depth and the 3-D points are what
the drone takes off with.
"""

from __future__ import annotations

import itertools
import math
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
    generated: MatchStats  # drone image vs the scene generated at the nominal seat
    kept_2sigma: int  # matches kept by the 2σ coordinate-error rule
    score_px: float  # median re-projection error of the winner
    points_world: F64  # the 3-D points handed to the drone (N, 3)
    depth_m: F32  # rendered depth at the estimate (drone camera, full size)
    candidates: int  # poses tried by the offset search


_SIFT = None


def sift() -> cv2.SIFT:
    global _SIFT  # noqa: PLW0603 - one detector object; cv2 objects are not picklable per call
    if _SIFT is None:
        _SIFT = cv2.SIFT_create(nfeatures=2500)  # type: ignore[attr-defined]
    return _SIFT  # type: ignore[no-any-return]


def gray(rgb: U8) -> U8:
    return np.asarray(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), dtype=np.uint8) if rgb.ndim == 3 else rgb


def match_sift(
    img_a: U8, img_b: U8, mask_b: npt.NDArray[np.uint8] | None = None, ratio: float = 0.75
) -> tuple[F32, F32]:
    """Matched pixel coordinates (N, 2) in a and b after the ratio test."""
    det = sift()
    ka, da = det.detectAndCompute(gray(img_a), None)
    kb, db = det.detectAndCompute(gray(img_b), mask_b)
    if da is None or db is None or len(ka) < 2 or len(kb) < 2:
        return np.zeros((0, 2), np.float32), np.zeros((0, 2), np.float32)
    pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(da, db, k=2)
    good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < ratio * p[1].distance]
    pa = np.array([ka[m.queryIdx].pt for m in good], np.float32).reshape(-1, 2)
    pb = np.array([kb[m.trainIdx].pt for m in good], np.float32).reshape(-1, 2)
    return pa, pb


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


def offset_search(
    X: F64,
    uv_drone: F64,
    K: F64,
    T_world_body_nominal: F64,
    T_body_camera: F64,
    *,
    span_m: float = 0.06,
    span_rad: float = math.radians(6.0),
    levels: int = 3,
    tol_px: float = 3.0,
) -> tuple[F64, float, int]:
    """Brute-force search of the seat offset (dx, dy, dyaw) around the nominal seat.

    The drone sits on the deck, so its height, roll and pitch are the deck's; what a hand placement
    gets wrong is where on the deck and which way it points. Every candidate on a 9 × 9 × 9 grid
    re-projects the matched 3-D points; its score is how many land within ``tol_px`` of their drone
    keypoints (robust to wrong matches), ties broken by their mean error. Three levels, each a
    quarter of the previous step around the best so far. Returns the best body pose, the median
    re-projection error of its inliers (px) and the number of candidates tried.
    """
    steps = np.arange(-4, 5)
    best = np.zeros(3)
    best_key = (-1, math.inf)
    tried = 0
    step = np.array([span_m / 4.0, span_m / 4.0, span_rad / 4.0])
    centre = np.zeros(3)
    for _ in range(levels):
        for ix, iy, ia in itertools.product(steps, steps, steps):
            cand = centre + step * (ix, iy, ia)
            uv, z = _project(X, K, _candidate(T_world_body_nominal, cand) @ T_body_camera)
            if np.count_nonzero(z > 0.05) < len(z) // 2:
                continue
            err = np.linalg.norm(uv - uv_drone, axis=1)
            good = err <= tol_px
            n = int(good.sum())
            key = (n, float(err[good].mean()) if n else math.inf)
            tried += 1
            if key[0] > best_key[0] or (key[0] == best_key[0] and key[1] < best_key[1]):
                best_key, best = key, cand
        centre = best
        step = step / 4.0
    T = _candidate(T_world_body_nominal, best)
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
) -> PreflightResult:
    """Scene generation at the nominal seat, SIFT, the 2σ rule and the pose-offset search."""
    drone_rgb, intr = rectified(drone_rgb, intr)
    K = geometry.K_of(intr)
    T_nom_wc = T_world_body_nominal @ T_body_camera
    view = render(pmap, T_nom_wc, intr)
    mask = (view.depth_m > 0).astype(np.uint8) * 255
    pa, pb = match_sift(drone_rgb, view.color, mask)
    gen = stats(pa, pb)
    keep = two_sigma(pa, pb)
    pa_k, pb_k = pa[keep], pb[keep]
    # lift the generated image's keypoints to 3-D through the rendered depth
    ui = np.clip(np.round(pb_k[:, 0]).astype(int), 0, intr.width - 1)
    vi = np.clip(np.round(pb_k[:, 1]).astype(int), 0, intr.height - 1)
    z = view.depth_m[vi, ui].astype(np.float64)
    ok = z > 0
    rays = np.stack([(pb_k[:, 0] - K[0, 2]) / K[0, 0], (pb_k[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(pb_k))], 1)
    Xc = rays[ok] * z[ok, None]
    X = Xc @ T_nom_wc[:3, :3].T + T_nom_wc[:3, 3]
    uv_d = pa_k[ok].astype(np.float64)
    empty = np.zeros((0, 3))
    if len(X) < min_points:
        return PreflightResult(
            False,
            f"only {len(X)} matched 3-D points (need {min_points})",
            T_world_body_nominal,
            np.zeros(3),
            0.0,
            gen,
            int(keep.sum()),
            math.inf,
            empty,
            view.depth_m,
            0,
        )
    T_est, score, tried = offset_search(X, uv_d, K, T_world_body_nominal, T_body_camera)
    # the scene generated at the recovered seat: its matches now name the same pixel (Fig. 11)
    best_view = render(pmap, T_est @ T_body_camera, intr)
    pa2, pb2 = match_sift(drone_rgb, best_view.color, (best_view.depth_m > 0).astype(np.uint8) * 255)
    gen = stats(pa2, pb2)
    depth = best_view.depth_m
    off = T_est[:3, 3] - T_world_body_nominal[:3, 3]
    off_yaw = geometry.wrap_angle(geometry.yaw_of(T_est) - geometry.yaw_of(T_world_body_nominal))
    reason = (
        f"{gen.matches} SIFT matches, {int(keep.sum())} within 2σ, seat offset "
        f"({off[0] * 100:.1f}, {off[1] * 100:.1f}, {off[2] * 100:.1f}) cm / {math.degrees(off_yaw):.1f}°, "
        f"median re-projection {score:.2f} px over {tried} candidate poses"
    )
    return PreflightResult(True, reason, T_est, off, off_yaw, gen, int(keep.sum()), score, X, depth, tried)


def raw_view_stats(drone_rgb: U8, rover_rgb: U8) -> MatchStats:
    """Fig. 10: the drone image against the rover's own camera image, no scene generation."""
    pa, pb = match_sift(drone_rgb, rover_rgb)
    return stats(pa, pb)
