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
from resight import geometry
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
        _SIFT = cv2.SIFT_create(nfeatures=2500)
    return _SIFT


def gray(rgb: U8) -> U8:
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if rgb.ndim == 3 else rgb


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
    return keep


def _project(X: F64, K: F64, T_world_camera: F64) -> tuple[F64, F64]:
    T_cw = geometry.inv_T(T_world_camera)
    Xc = X @ T_cw[:3, :3].T + T_cw[:3, 3]
    z = Xc[:, 2]
    uv = (Xc[:, :2] / np.maximum(z, 1e-6)[:, None]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    return uv, z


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
) -> tuple[F64, float, int]:
    """Brute-force search of (dx, dy, dz, dyaw) around the nominal seat; returns the best body pose,
    its median re-projection error (px) and the number of candidates tried."""
    best = np.zeros(4)
    best_score = math.inf
    tried = 0
    step_m, step_rad = span_m / 3.0, span_rad / 3.0
    centre = np.zeros(4)
    for _ in range(levels):
        grid_m = np.arange(-3, 4) * step_m
        grid_r = np.arange(-3, 4) * step_rad
        for dx, dy, dz, dyaw in itertools.product(grid_m, grid_m, grid_m, grid_r):
            cand = centre + (dx, dy, dz, dyaw)
            T = T_world_body_nominal.copy()
            T[:3, :3] = geometry.rot_z(cand[3]) @ T[:3, :3]
            T[:3, 3] += cand[:3]
            uv, z = _project(X, K, T @ T_body_camera)
            if np.count_nonzero(z > 0.05) < len(z) // 2:
                continue
            score = float(np.median(np.linalg.norm(uv - uv_drone, axis=1)))
            tried += 1
            if score < best_score:
                best_score, best = score, cand
        centre = best
        step_m, step_rad = step_m / 3.0, step_rad / 3.0
    T = T_world_body_nominal.copy()
    T[:3, :3] = geometry.rot_z(best[3]) @ T[:3, :3]
    T[:3, 3] += best[:3]
    return T, best_score, tried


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
    depth = render(pmap, T_est @ T_body_camera, intr).depth_m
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
