"""The drone's visual odometry (paper IV.C, Fig. 13, eq. 3). Pure: images and arrays in, poses out.

- Long-term features: ``goodFeaturesToTrack`` at the hand-over, tracked for the whole flight.
- Short-term features: FAST, re-detected whenever the tracked set thins out.
- Pyramidal Lucas–Kanade flow with a forward–backward check. The initial guess of every track is the
  commanded motion's predicted track (Fig. 7): a feature with a 3-D point is projected through the
  predicted pose; one without is moved by the predicted rotation's homography ``K R Kᵀ⁻¹`` (a rotation
  needs no 3-D, paper III.B).
- Pose from the rover's 3-D points by minimising the reprojection error (eq. 3): ``solvePnPRansac``
  seeded with the predicted pose, then ``solvePnPRefineLM`` on the inliers. The 3-D points come from the
  pre-flight hand-over (the rendered view at the seat: depth / point ids) and, for re-detected short-term
  features, from a depth provider (the renderer at the current estimate) when there is one.
- When the drone's attitude sensor gives roll and pitch (``gravity_camera``), every PnP pose is refined
  with that tilt as a prior (MAP: reprojection error + the direction of gravity in the camera). A view
  filled by one roughly fronto-parallel surface (a cabinet door) makes pitch and height nearly
  interchangeable for PnP; the prior removes that ambiguity and leaves yaw to the images (III.B).
- When too few features have a 3-D point (e.g. after a 90° turn into a part of the room the rover never
  saw), the rotation is still measured from 2-D tracks under the pure-rotation model (Kabsch on bearing
  vectors) and the position is left to the filter.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
from resight import geometry

log = logging.getLogger(__name__)

F64 = npt.NDArray[np.float64]
F32 = npt.NDArray[np.float32]
U8 = npt.NDArray[np.uint8]

DepthProvider = Callable[[F64], npt.NDArray[np.float32] | None]
"""T_world_camera → depth image (m, 0 or NaN = unknown) of the rover's map, at the drone camera's
resolution or the VO's working resolution (resized to the working resolution)."""

RenderProvider = Callable[[F64], tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32]] | None]
"""T_world_camera → (colour or grey image, depth in m with 0 = nothing) of the rover's map rendered
there (``resight.render.render(pmap, T, intr)``), same aspect as the drone camera; any resolution
(resized to the VO's working resolution). Used for the map-anchored pose, synchronously."""


@dataclass(frozen=True)
class RenderedView:
    """The rover's map rendered at ``T_world_camera``: colour (or grey) and depth (m, 0 = nothing),
    same aspect as the drone camera, any resolution."""

    color: npt.NDArray[np.uint8]
    depth_m: npt.NDArray[np.float32]
    T_world_camera: F64


@dataclass(frozen=True)
class VoParams:
    scale: float = 0.5  # work on a downscaled image (speed); intrinsics scaled with it ...
    min_width_px: int = 480  # ... but never below this width (a half-resolution input is kept)
    max_long: int = 250
    long_quality: float = 0.01
    long_min_dist_px: int = 8
    fast_threshold: int = 20
    max_short: int = 250
    redetect_below: int = 160
    # 15 px: 2.4 ms per LK call of 500 points at 480 × 360 (21 px: 3.2 ms); lock-step seeds 0-19 land
    # 20/20 either way (15 px: mean 1.39 cm, max 2.49 cm)
    lk_win_px: int = 15
    lk_levels: int = 3
    fb_max_px: float = 1.0
    min_pnp: int = 15
    ransac_px: float = 2.0
    min_rotation_tracks: int = 12
    max_jump_m: float = 0.5  # a PnP pose this far from the prediction is refused
    # map-anchored pose (render the rover's map at the predicted pose, LK rendered → live, PnP)
    anchor_every: int = 3  # frames between anchors (also whenever PnP inliers drop) when frames carry no time
    # ... and with frame times (the tracker's): seconds between anchors, whatever the frame rate (3 frames
    # at the lock-step 15 fps; 6 at the Tello's 30 fps, where every 3 frames would double the renders
    # and the anchors' matching for the same drift)
    anchor_period_s: float = 0.2
    anchor_below_inliers: int = 60
    # ... and, below it, once they fall under this share of the last anchor's inliers: an anchor that left
    # fewer than anchor_below_inliers is not tried again on every frame (lock-step seed 0: 62 of 224
    # anchors were inlier-triggered, 23 of them refused; with the share 6.9 -> 5.6 anchors per simulated
    # second; seeds 0-9 land 10/10 either way, mean 3.0 -> 2.6 cm, max 5.7 -> 5.2 cm). Off by default
    # (math.inf: the old rule) until it holds live: with it and the height gate, the quiet live bench
    # (seed 0) missed the deck by 25 cm after 191 s, and chaos landed 6 of 9; without both, 3 of 3 in
    # 35 s each, 0.6-2.1 cm (reports/2026-12-25)
    anchor_inlier_drop: float = math.inf
    anchor_max_features: int = 300
    anchor_quality: float = 0.005
    anchor_min_dist_px: int = 7
    anchor_blur_sigma_px: float = 0.8  # the surfel render is slightly blurrier than the live image
    anchor_patch_half_px: int = 7  # NCC patch (2·7+1)² of the rendered view ...
    anchor_search_px: int = 16  # ... searched ± this far in the half-resolution live image, then
    anchor_fine_search_px: int = 4  # ± this far at full resolution around the coarse pose
    anchor_min_ncc: float = 0.7  # 0.8 refused most fine matches on a one-keyframe map (seed 5: 60 vs 236 anchors)
    anchor_min_inliers: int = 30
    anchor_min_inlier_ratio: float = 0.4
    anchor_max_rms_px: float = 1.2
    anchor_max_jump_m: float = 0.3
    anchor_max_jump_rad: float = 0.15
    # anchors refused only for their jump, that agree with each other (the same correction, within
    # anchor_agree_m, anchor_agree_n of them in anchor_agree_window_s): the estimate is what is wrong
    # (its σ says centimetres, the map says 18 cm — lock-step hover drift seed 7, over the deck, 29
    # anchors in a row refused at 0.16-0.21 m). The last one is taken and the filter re-seated on it
    anchor_agree_n: int = 3
    anchor_agree_m: float = 0.03
    anchor_agree_window_s: float = 1.0
    anchor_agree_min_inliers: int = 40
    # the attitude sensor's roll and pitch as a prior on every PnP pose (σ of the tilt, rad): a
    # mostly planar view leaves pitch and height nearly interchangeable, the ARS is not ambiguous
    tilt_sigma_rad: float = math.radians(1.0)
    tilt_sigma_px: float = 1.0  # the reprojection error's σ the prior is weighed against
    # the drone's own height reading (Tello ``h`` above the take-off point, with the take-off point's
    # height) as a gate on every PnP pose: a pose whose camera is further than this from the height the
    # reading puts it at is refused. Over the deck, facing far walls over a plain floor, PnP has a second
    # minimum ~10 cm forward and ~6 cm low that the anchors can lock onto (lock-step hover drift, seed 7).
    # 0.05 m did that in lock-step; live, where the state and the video frames arrive with different
    # latencies (0.1 s at 0.5 m/s of climb is 5 cm), it refused every VO pose for 2-4 s at a time and cost
    # missions (see anchor_inlier_drop): off (math.inf) by default until it allows for the reading's age
    height_gate_m: float = math.inf


@dataclass(frozen=True)
class VoResult:
    T_world_camera: F64 | None  # None when VO is lost
    rotation_only: bool
    n_tracked: int
    n_inliers: int
    rms_px: float
    sigma_m: float  # position standard deviation estimated from the residual
    anchored: bool = False  # the pose is the map-anchored one (absolute, no accumulated drift)
    # the anchor was taken against the estimate's σ, on anchors that agreed: re-seat the filter on it
    reanchored: bool = False
    # the camera heading the pose's pixels (with the tilt) alone give, and its variance (rad, rad²)
    heading_img: tuple[float, float] | None = None


def to_gray(image: npt.NDArray[np.uint8]) -> U8:
    if image.ndim == 2:
        return image
    return np.asarray(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), dtype=np.uint8)


def backproject(pts: F32, depth: npt.NDArray[np.float32], K: F64, T_world_camera: F64) -> F64:
    """World points of pixels ``pts`` (N×2) with depth lookup; NaN rows where the depth is unknown."""
    h, w = depth.shape
    u = np.clip(np.round(pts[:, 0]).astype(int), 0, w - 1)
    v = np.clip(np.round(pts[:, 1]).astype(int), 0, h - 1)
    z = depth[v, u].astype(np.float64)
    z[~np.isfinite(z) | (z <= 0)] = np.nan
    x = (pts[:, 0] - K[0, 2]) / K[0, 0] * z
    y = (pts[:, 1] - K[1, 2]) / K[1, 1] * z
    Xc = np.stack([x, y, z], axis=1)
    return np.asarray(Xc @ T_world_camera[:3, :3].T + T_world_camera[:3, 3], dtype=np.float64)


def project(X_world: F64, K: F64, T_world_camera: F64) -> tuple[F64, F64]:
    """Pixels (N×2) and camera depth (N) of world points."""
    T_cw = geometry.inv_T(T_world_camera)
    Xc = X_world @ T_cw[:3, :3].T + T_cw[:3, 3]
    z = Xc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([K[0, 0] * Xc[:, 0] / z + K[0, 2], K[1, 1] * Xc[:, 1] / z + K[1, 2]], axis=1)
    return uv, z


DOWN_WORLD: F64 = np.array([0.0, 0.0, -1.0])


def camera_heading(T_world_camera: F64) -> float:
    """The world heading (rad, ccw from +x) of the camera's optical axis."""
    f = T_world_camera[:3, 2]
    return math.atan2(float(f[1]), float(f[0]))


def refine_with_tilt(
    X: F64,
    uv: F64,
    K: F64,
    T_world_camera: F64,
    gravity_camera: F64 | None,
    sigma_px: float,
    sigma_tilt_rad: float,
    heading: tuple[float, float] | None = None,
) -> F64:
    """MAP refinement of a PnP pose: reprojection residuals (σ_px) plus the attitude sensor's tilt,
    the world's down direction seen in the camera (``gravity_camera``, unit) with σ_tilt, and, when
    given, its heading: ``(heading of the optical axis, σ)`` (rad), the attitude sensor's yaw."""
    return refine_pose(X, uv, K, T_world_camera, gravity_camera, sigma_px, sigma_tilt_rad, heading)[0]


def refine_pose(
    X: F64,
    uv: F64,
    K: F64,
    T_world_camera: F64,
    gravity_camera: F64 | None,
    sigma_px: float,
    sigma_tilt_rad: float,
    heading: tuple[float, float] | None = None,
) -> tuple[F64, float, float]:
    """:func:`refine_with_tilt`, and what the image (with the tilt) alone says of the heading: (pose,
    that heading, its variance rad²) — the heading prior taken back out of the posterior. Facing
    far walls its variance is large (a turn and a sideways shift look alike), near texture small.

    Gauss–Newton on a left perturbation of ``T_camera_world`` (δθ, δt), analytic Jacobians; a few
    iterations from the PnP pose converge (it is already close)."""
    T_cw = geometry.inv_T(T_world_camera)
    R, t = T_cw[:3, :3].copy(), T_cw[:3, 3].copy()
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    g_prior = None
    if gravity_camera is not None:
        g_prior = np.asarray(gravity_camera, np.float64) / np.linalg.norm(gravity_camera)
    n = len(X)
    n_tilt = 0 if g_prior is None else 3
    n_prior = n_tilt + (0 if heading is None else 1)
    J = np.zeros((0, 6))
    for _ in range(6):
        Xc = X @ R.T + t
        z = Xc[:, 2]
        if np.any(z <= 1e-3):
            break
        iz = 1.0 / z
        u = fx * Xc[:, 0] * iz + cx
        v = fy * Xc[:, 1] * iz + cy
        r = np.empty(2 * n + n_prior)
        r[0 : 2 * n : 2] = (u - uv[:, 0]) / sigma_px
        r[1 : 2 * n : 2] = (v - uv[:, 1]) / sigma_px
        J = np.zeros((2 * n + n_prior, 6))
        if g_prior is not None:
            g = R @ DOWN_WORLD
            r[2 * n : 2 * n + 3] = (g - g_prior) / sigma_tilt_rad
            J[2 * n : 2 * n + 3, :3] = -geometry.skew(g) / sigma_tilt_rad  # g' = (I + [δθ]×) g
        if heading is not None:
            psi, dpsi = _heading_and_gradient(R)
            r[-1] = geometry.wrap_angle(psi - heading[0]) / heading[1]
            J[-1, :3] = dpsi / heading[1]
        # d(proj)/d(Xc), Xc' = (I + [δθ]×) Xc + δt  ⇒  dXc/dδθ = −[Xc]×, dXc/dδt = I
        du = np.stack([fx * iz, np.zeros(n), -fx * Xc[:, 0] * iz * iz], axis=1)
        dv = np.stack([np.zeros(n), fy * iz, -fy * Xc[:, 1] * iz * iz], axis=1)
        for row, dp in ((0, du), (1, dv)):
            # dp · (−[Xc]× δθ) = (Xc × dp) · δθ
            J[row : 2 * n : 2, :3] = np.cross(Xc, dp) / sigma_px
            J[row : 2 * n : 2, 3:] = dp / sigma_px
        delta = np.linalg.lstsq(J, -r, rcond=None)[0]
        dR, _ = cv2.Rodrigues(delta[:3].reshape(3, 1))
        R = np.asarray(dR, dtype=np.float64) @ R
        t = np.asarray(dR, dtype=np.float64) @ t + delta[3:]
        if float(np.linalg.norm(delta)) < 1e-7:
            break
    T_out = geometry.inv_T(geometry.make_T(R, t))
    # the heading's variance from the pixels and the tilt: (J_imgᵀ J_img)⁻¹ through ∂ψ/∂δθ
    psi, dpsi = _heading_and_gradient(R)
    a_psi = np.r_[dpsi, np.zeros(3)]
    J_img = J[: 2 * n + n_tilt] if len(J) else J
    try:
        cov = np.linalg.inv(J_img.T @ J_img)
        var_img = float(a_psi @ cov @ a_psi)
    except np.linalg.LinAlgError:
        var_img = math.inf
    if heading is None or not math.isfinite(var_img) or var_img <= 0:
        return T_out, psi, var_img if var_img > 0 else math.inf
    # posterior ψ = (ψ_img / v_img + ψ_prior / v_prior) v_post  ⇒  ψ_img = ψ + v_img / v_prior (ψ − ψ_prior)
    psi_img = psi + var_img / heading[1] ** 2 * geometry.wrap_angle(psi - heading[0])
    return T_out, geometry.wrap_angle(psi_img), var_img


def _heading_and_gradient(R_camera_world: F64) -> tuple[float, F64]:
    """The optical axis' world heading ψ and ∂ψ/∂δθ for a left perturbation of ``R_camera_world``:
    the axis in the world f = Rᵀ z; R' = (I + [δθ]×) R  ⇒  f' = f + Rᵀ [z]× δθ."""
    z_cam = np.array([0.0, 0.0, 1.0])
    f = R_camera_world.T @ z_cam
    nxy = max(1e-9, float(f[0] ** 2 + f[1] ** 2))
    dpsi_df = np.array([-f[1], f[0], 0.0]) / nxy
    return math.atan2(float(f[1]), float(f[0])), np.asarray(dpsi_df @ R_camera_world.T @ geometry.skew(z_cam))


def _kabsch(a: F64, b: F64) -> F64:
    """Rotation R minimising Σ |b − R a|² (rows are vectors)."""
    H = a.T @ b
    U, _s, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    D = np.diag([1.0, 1.0, d])
    return np.asarray(Vt.T @ D @ U.T, dtype=np.float64)


def rotation_from_bearings(
    b1: F64, b2: F64, rng: np.random.Generator, iters: int = 60, thr_rad: float = 0.004
) -> tuple[F64 | None, npt.NDArray[np.bool_]]:
    """R with b2 ≈ R b1 (unit bearings, N×3), RANSAC over 2-point samples then a Kabsch refit."""
    n = len(b1)
    best = np.zeros(n, dtype=bool)
    if n < 3:
        return None, best
    for _ in range(iters):
        idx = rng.choice(n, 2, replace=False)
        R = _kabsch(b1[idx], b2[idx])
        err = np.linalg.norm(b2 - b1 @ R.T, axis=1)
        inl = err < thr_rad
        if inl.sum() > best.sum():
            best = inl
    if best.sum() < 3:
        return None, best
    return _kabsch(b1[best], b2[best]), best


def ncc_match(
    src: U8,
    dst: U8,
    pts: F32,
    half_px: int,
    search_px: int,
    min_score: float,
    guess: F32 | None = None,
    unique: bool = True,
) -> tuple[F32, npt.NDArray[np.bool_]]:
    """Where each patch of ``src`` around ``pts`` (N×2) is in ``dst``: normalised cross-correlation
    (gain- and offset-invariant: the surfel render's shading differs from the live camera's) over a
    ±``search_px`` window (around ``guess`` if given, else around ``pts``), sub-pixel by a parabola
    through the peak; ``unique``: refuse a match with a second peak nearly as good (wide searches;
    a narrow search around a good guess has no room for one). Returns (N×2, found)."""
    h, w = src.shape
    n = len(pts)
    out = np.full((n, 2), np.nan, np.float32)
    ok = np.zeros(n, bool)
    if n == 0:
        return out, ok
    m = half_px + search_px
    g = pts if guess is None else guess
    # what can be decided for all points at once: rounding, bounds, the template's contrast (from
    # integral images: the same population σ as ``tpl.std()``); the loop runs matchTemplate only
    p = np.asarray(pts, np.float64).reshape(-1, 2)
    q = np.asarray(g, np.float64).reshape(-1, 2)
    fin = np.isfinite(q).all(axis=1) & np.isfinite(p).all(axis=1)
    xi = np.where(fin, np.rint(p[:, 0]), -(10**6)).astype(np.int64)
    yi = np.where(fin, np.rint(p[:, 1]), -(10**6)).astype(np.int64)
    gxi = np.where(fin, np.rint(q[:, 0]), -(10**6)).astype(np.int64)
    gyi = np.where(fin, np.rint(q[:, 1]), -(10**6)).astype(np.int64)
    inside = fin & (xi - half_px >= 0) & (yi - half_px >= 0) & (xi + half_px < w) & (yi + half_px < h)
    inside &= (gxi - m >= 0) & (gyi - m >= 0) & (gxi + m < w) & (gyi + m < h)
    idx = np.flatnonzero(inside)
    if len(idx) == 0:
        return out, ok
    s1, s2 = cv2.integral2(src, sdepth=cv2.CV_64F, sqdepth=cv2.CV_64F)
    y0, y1, x0, x1 = yi[idx] - half_px, yi[idx] + half_px + 1, xi[idx] - half_px, xi[idx] + half_px + 1
    area = float((2 * half_px + 1) ** 2)
    tot = s1[y1, x1] - s1[y0, x1] - s1[y1, x0] + s1[y0, x0]
    tot2 = s2[y1, x1] - s2[y0, x1] - s2[y1, x0] + s2[y0, x0]
    sd = np.sqrt(np.maximum(tot2 / area - (tot / area) ** 2, 0.0))
    idx = idx[sd >= 2.0]
    for i, x, y, gx, gy in zip(
        idx.tolist(), xi[idx].tolist(), yi[idx].tolist(), gxi[idx].tolist(), gyi[idx].tolist(), strict=True
    ):
        tpl = src[y - half_px : y + half_px + 1, x - half_px : x + half_px + 1]
        r = cv2.matchTemplate(dst[gy - m : gy + m + 1, gx - m : gx + m + 1], tpl, cv2.TM_CCOEFF_NORMED)
        _mn, mx, _l, loc = cv2.minMaxLoc(r)
        bx, by = loc
        if mx < min_score or not (0 < bx < r.shape[1] - 1 and 0 < by < r.shape[0] - 1):
            continue
        # float32 scalars, as the parabola has always been computed (float64 moves the sub-pixel by ~1e-7
        # px, enough to change a RANSAC draw downstream)
        c, lx, rx, uy, dy_ = r[by, bx], r[by, bx - 1], r[by, bx + 1], r[by - 1, bx], r[by + 1, bx]
        # the best match must be unique: no second peak nearly as good further than 2 px away
        if unique:
            r[max(0, by - 2) : by + 3, max(0, bx - 2) : bx + 3] = -1
            if float(r.max()) > mx - 0.05:
                continue
        dx = (lx - rx) / (2 * (lx - 2 * c + rx) - 1e-9)
        dy = (uy - dy_) / (2 * (uy - 2 * c + dy_) - 1e-9)
        out[i] = (gx + bx - search_px + min(0.5, max(-0.5, dx)), gy + by - search_px + min(0.5, max(-0.5, dy)))
        ok[i] = True
    return out, ok


class DroneVO:
    """Tracks features frame to frame and estimates ``T_world_camera`` from the rover's 3-D points."""

    def __init__(self, K_full: F64, params: VoParams | None = None, seed: int = 0) -> None:
        self.params = params or VoParams()
        self.K_full = np.asarray(K_full, dtype=np.float64).copy()
        self.scale = self.params.scale
        self.K = self._scaled_K(self.scale)
        self._since_anchor = 0
        self._anchor_t_s = -math.inf  # frame time of the last anchor
        self._anchor_inliers = math.inf  # inliers the last anchor left
        self._frame_t_s: float | None = None  # of the last frame (None: frames carry no time)
        self._frame_dt_s = 0.0  # the last interval between frames
        self.n_anchored = 0
        self.n_reanchored = 0
        # anchors refused for their jump alone: (frame time or count, correction vector)
        self._refused: list[tuple[float, F64]] = []
        self._reanchored = False
        self._frames = 0
        self.rng = np.random.default_rng(seed)
        self.prev: U8 | None = None
        self.pts: F32 = np.zeros((0, 2), np.float32)
        self.X: F64 = np.zeros((0, 3))
        self.long: npt.NDArray[np.bool_] = np.zeros(0, bool)
        self.T_world_camera: F64 | None = None
        # the world's down direction in the current camera frame from the attitude sensor (roll,
        # pitch), when known: the tilt prior of every PnP pose
        self.gravity_camera: F64 | None = None
        # the heading of the camera's optical axis from the attitude sensor's yaw, with its σ (rad),
        # when known: the heading prior of every PnP pose
        self.heading_camera: tuple[float, float] | None = None
        # what the last accepted PnP pose's pixels (and tilt) alone say of the heading: (rad, var rad²)
        self.heading_img: tuple[float, float] | None = None
        # the camera centre's world height from the drone's height reading, when known: the gate of
        # every PnP pose (``height_gate_m``); poses it refused
        self.height_camera_m: float | None = None
        self.height_refusals = 0
        # asynchronous anchors (no render provider): the pose a render is wanted at, the one asked
        # for and not answered yet, and an answer delivered for the next step
        self.asynchronous = False
        self.render_wanted: F64 | None = None
        self.render_outstanding = False
        self._delivered: RenderedView | None = None
        self._fast: Any = cv2.FastFeatureDetector_create(threshold=self.params.fast_threshold)  # type: ignore[attr-defined]

    def _scaled_K(self, s: float) -> F64:
        K = self.K_full.copy()
        K[0, :] *= s
        K[1, :] *= s
        K[0, 2] = (self.K_full[0, 2] + 0.5) * s - 0.5
        K[1, 2] = (self.K_full[1, 2] + 0.5) * s - 0.5
        return K

    def _set_scale(self, width_px: int) -> None:
        """The working scale for input images ``width_px`` wide (never below ``min_width_px``)."""
        p = self.params
        self.scale = max(p.scale, min(1.0, p.min_width_px / max(1, width_px)))
        self.K = self._scaled_K(self.scale)

    def _prep(self, image: npt.NDArray[np.uint8]) -> U8:
        g = to_gray(image)
        s = self.scale
        if s != 1.0:
            small = cv2.resize(g, (round(g.shape[1] * s), round(g.shape[0] * s)), interpolation=cv2.INTER_AREA)
            return np.asarray(small, dtype=np.uint8)
        return np.asarray(g, dtype=np.uint8)

    def _scaled_depth(self, depth: npt.NDArray[np.float32], shape: tuple[int, ...]) -> npt.NDArray[np.float32]:
        if depth.shape == shape[:2]:
            return depth
        d = np.where(np.isfinite(depth), depth, 0).astype(np.float32)
        return np.asarray(cv2.resize(d, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST), np.float32)

    def _detect(self, gray: U8, kind: str, exclude: F32, limit: int) -> F32:
        mask = np.full(gray.shape, 255, np.uint8)
        r = max(3, self.params.long_min_dist_px)
        for x, y in exclude:
            cv2.circle(mask, (int(x), int(y)), r, 0, -1)
        if kind == "long":
            c = cv2.goodFeaturesToTrack(
                gray,
                maxCorners=limit,
                qualityLevel=self.params.long_quality,
                minDistance=self.params.long_min_dist_px,
                mask=mask,
            )
            return np.zeros((0, 2), np.float32) if c is None else c.reshape(-1, 2).astype(np.float32)
        kps = self._fast.detect(gray, mask)
        kps = sorted(kps, key=lambda k: -k.response)
        out: list[tuple[float, float]] = []
        taken = np.zeros(gray.shape, bool)
        for k in kps:
            x, y = int(k.pt[0]), int(k.pt[1])
            if taken[y, x]:
                continue
            taken[max(0, y - r) : y + r, max(0, x - r) : x + r] = True
            out.append(k.pt)
            if len(out) >= limit:
                break
        return np.asarray(out, np.float32).reshape(-1, 2)

    def start(self, image: npt.NDArray[np.uint8], T_world_camera: F64, depth_m: npt.NDArray[np.float32]) -> int:
        """Hand-over: features of the first drone image get their 3-D points from the rendered depth
        of the rover's map at the seat pose. Returns how many features have a 3-D point."""
        self._set_scale(image.shape[1])
        g = self._prep(image)
        d = self._scaled_depth(depth_m, g.shape)
        long = self._detect(g, "long", np.zeros((0, 2), np.float32), self.params.max_long)
        short = self._detect(g, "short", long, self.params.max_short)
        self.pts = np.vstack([long, short]).astype(np.float32)
        self.long = np.r_[np.ones(len(long), bool), np.zeros(len(short), bool)]
        self.X = backproject(self.pts, d, self.K, T_world_camera)
        self.prev = g
        self.T_world_camera = T_world_camera.copy()
        self._since_anchor = 10**6  # anchor on the first step
        self._anchor_t_s = -math.inf
        self._anchor_inliers = math.inf
        self.render_wanted, self.render_outstanding, self._delivered = None, False, None
        return int(np.isfinite(self.X[:, 0]).sum())

    def deliver(self, view: RenderedView) -> None:
        """An asynchronous render came back: the next step anchors on it (whatever pose it was
        rendered at; the match starts from the estimate of that step)."""
        self._delivered = view
        self.render_outstanding = False

    def render_failed(self) -> None:
        """An asynchronous render will not come back: a later step asks again."""
        self.render_outstanding = False

    def _view(self, T_ref: F64, render_provider: RenderProvider | None) -> RenderedView | None:
        """The map rendered for an anchor at ``T_ref``: from the provider now, or (asynchronous) the
        view delivered since the last step, else a request for one at ``T_ref``."""
        if render_provider is not None:
            out = render_provider(T_ref)
            return None if out is None else RenderedView(out[0], out[1], T_ref)
        if not self.asynchronous:
            return None
        view, self._delivered = self._delivered, None
        if view is None and not self.render_outstanding:
            self.render_wanted = T_ref.copy()
        return view

    def step(
        self,
        image: npt.NDArray[np.uint8],
        T_world_camera_pred: F64,
        depth_provider: DepthProvider | None = None,
        render_provider: RenderProvider | None = None,
        allow_rotation_only: bool = True,
        sigma_pred_m: float | None = None,
        tilt_known: bool = False,
        t_s: float | None = None,
        height_camera_m: float | None = None,
        heading_camera: tuple[float, float] | None = None,
    ) -> VoResult:
        """Track into ``image``; ``T_world_camera_pred`` is the pose the commanded motion predicts.

        With a ``render_provider`` the pose is periodically (every ``anchor_every`` frames, and
        whenever the PnP inliers drop) anchored to the rover's map: the map rendered at the
        current estimate, features found in the RENDERED image get their exact map points from the
        rendered depth through the render pose, LK associates them with the live image, and PnP on
        those pairs gives an absolute pose; its inliers become the new 3-D tracks. New short-term
        features then get no 3-D point from the depth at the (erroneous) estimate. Without one,
        ``depth_provider`` gives re-detected features their 3-D points (old behaviour).
        ``allow_rotation_only=False`` (a translation is commanded) turns off the pure-rotation
        fallback, whose model is wrong while the drone translates. ``sigma_pred_m`` (the filter's
        position σ) gates the anchor: it may move the pose at most 5σ + 8 cm. ``tilt_known``: the
        predicted pose's roll and pitch come from the attitude sensor; every PnP pose is refined with
        them as a prior (σ ``tilt_sigma_rad``). ``t_s``: the frame's time; with it anchors are
        ``anchor_period_s`` apart, without it ``anchor_every`` frames. ``height_camera_m``: the camera
        centre's world height from the drone's own height reading; every PnP pose further than
        ``height_gate_m`` from it is refused. ``heading_camera``: (heading of the optical axis, σ) in
        rad from the attitude sensor's yaw; every PnP pose is refined with it as a prior. Facing far
        walls, a sideways shift and a turn look alike to PnP (25 cm at 3 m is 5°); the yaw sensor is
        not fooled."""
        p = self.params
        self._frames += 1
        self._reanchored = False
        known = height_camera_m is not None and math.isfinite(height_camera_m)
        self.height_camera_m = height_camera_m if known else None
        if t_s is not None:
            if self._frame_t_s is not None:
                self._frame_dt_s = max(0.0, t_s - self._frame_t_s)
            self._frame_t_s = t_s
        self.gravity_camera = T_world_camera_pred[:3, :3].T @ DOWN_WORLD if tilt_known else None
        self.heading_camera = heading_camera
        g = self._prep(image)
        if self.prev is None or self.T_world_camera is None:
            raise RuntimeError("DroneVO.step before start()")
        h, w = g.shape
        n = len(self.pts)
        if n == 0:
            # every track was lost (a blinded or featureless stretch): start again from the map
            # (an anchor at the prediction) or, failing that, from fresh 2-D features of this frame
            self.prev = g
            self.T_world_camera = T_world_camera_pred.copy()
            view = self._view(T_world_camera_pred, render_provider)
            if view is not None:
                a = self._anchor(g, view, T_world_camera_pred, self._anchor_jump(sigma_pred_m))
                if a is not None:
                    T_a, pts_a, X_a, n_a, rms_a, sigma_a = a
                    self.pts, self.X = pts_a.astype(np.float32), X_a
                    self.long = np.ones(len(pts_a), bool)
                    self.T_world_camera = T_a
                    self._since_anchor, self._anchor_t_s = 0, t_s if t_s is not None else -math.inf
                    self._anchor_inliers = n_a
                    self.n_anchored += 1
                    return VoResult(
                        T_a,
                        False,
                        len(self.pts),
                        n_a,
                        rms_a,
                        sigma_a,
                        True,
                        reanchored=self._reanchored,
                        heading_img=self.heading_img,
                    )
            self._replenish(g, None if self._map_anchored(render_provider) else depth_provider)
            self._prefetch(True)
            return VoResult(None, False, len(self.pts), 0, math.nan, math.inf)
        # Fig. 7: predicted tracks as the initial guess
        guess = self.pts.astype(np.float64).copy()
        has3d = np.isfinite(self.X[:, 0])
        if has3d.any():
            uv, z = project(self.X[has3d], self.K, T_world_camera_pred)
            ok = (z > 0.05) & np.isfinite(uv).all(axis=1)
            sel = np.flatnonzero(has3d)[ok]
            guess[sel] = uv[ok]
        R_rel = (geometry.inv_T(T_world_camera_pred) @ self.T_world_camera)[:3, :3]  # prev cam → pred cam
        Hrot = self.K @ R_rel @ np.linalg.inv(self.K)
        if (~has3d).any():
            q = np.c_[self.pts[~has3d], np.ones((~has3d).sum())] @ Hrot.T
            guess[~has3d] = q[:, :2] / q[:, 2:3]
        guess = np.clip(guess, -w, 2 * w).astype(np.float32)
        lk = dict(
            winSize=(p.lk_win_px, p.lk_win_px),
            maxLevel=p.lk_levels,
            criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01),
        )
        nxt, st, _err = cv2.calcOpticalFlowPyrLK(  # type: ignore[call-overload]
            self.prev,
            g,
            self.pts.reshape(-1, 1, 2),
            guess.reshape(-1, 1, 2).copy(),
            flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
            **lk,
        )
        back, st2, _ = cv2.calcOpticalFlowPyrLK(  # type: ignore[call-overload]
            g, self.prev, nxt, self.pts.reshape(-1, 1, 2).copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk
        )
        nxt = nxt.reshape(-1, 2)
        fb = np.linalg.norm(back.reshape(-1, 2) - self.pts, axis=1)
        good = (st.ravel() == 1) & (st2.ravel() == 1) & (fb < p.fb_max_px)
        good &= (nxt[:, 0] >= 0) & (nxt[:, 0] < w) & (nxt[:, 1] >= 0) & (nxt[:, 1] < h)
        prev_pts = self.pts[good]
        self.pts, self.X, self.long = nxt[good].astype(np.float32), self.X[good], self.long[good]
        has3d = np.isfinite(self.X[:, 0])
        T_est: F64 | None = None
        rotation_only = False
        n_inl, rms, sigma = 0, math.nan, math.inf
        heading_img: tuple[float, float] | None = None
        if has3d.sum() >= p.min_pnp:
            T_est, n_inl, rms, inl = self._pnp(self.X[has3d], self.pts[has3d], T_world_camera_pred)
            if T_est is not None:
                heading_img = self.heading_img
                # drop 3-D outliers so they do not come back
                bad = np.flatnonzero(has3d)[~inl]
                self.X[bad] = np.nan
                depth = np.linalg.norm(self.X[has3d][inl] - T_est[:3, 3], axis=1)
                zmed = float(np.median(depth)) if len(depth) else 1.0
                sigma = max(
                    0.005 * max(1.0, 60.0 / max(1, n_inl)), rms / self.K[0, 0] * zmed / math.sqrt(max(1, n_inl)) * 3.0
                )
        anchored = False
        self._since_anchor += 1
        if self._map_anchored(render_provider) and (self._anchor_due(0.0) or T_est is None or self._few_inliers(n_inl)):
            T_ref = T_est if T_est is not None else T_world_camera_pred
            view = self._view(T_ref, render_provider)
            a = None if view is None else self._anchor(g, view, T_ref, self._anchor_jump(sigma_pred_m))
            if a is not None:
                T_est, pts_a, X_a, n_inl, rms, sigma = a
                heading_img = self.heading_img  # of the anchor's last PnP, the pose it returned
                anchored = True
                self._since_anchor, self._anchor_t_s = 0, t_s if t_s is not None else -math.inf
                self._anchor_inliers = n_inl
                self.n_anchored += 1
                # the anchor's inliers are the new 3-D tracks; 2-D-only tracks stay for rotation
                keep = ~np.isfinite(self.X[:, 0])
                if keep.any() and len(pts_a):
                    dmin = np.min(np.linalg.norm(self.pts[keep][:, None, :] - pts_a[None, :, :], axis=2), axis=1)
                    idx = np.flatnonzero(keep)[dmin < p.long_min_dist_px]
                    keep[idx] = False
                self.pts = np.vstack([pts_a, self.pts[keep]]).astype(np.float32)
                self.X = np.vstack([X_a, self.X[keep]])
                self.long = np.r_[np.ones(len(pts_a), bool), self.long[keep]]
                prev_pts = np.zeros((0, 2), np.float32)
        if T_est is None and allow_rotation_only and len(self.pts) >= p.min_rotation_tracks:
            Kinv = np.linalg.inv(self.K)
            b1 = np.c_[prev_pts, np.ones(len(prev_pts))] @ Kinv.T
            b2 = np.c_[self.pts, np.ones(len(self.pts))] @ Kinv.T
            b1 /= np.linalg.norm(b1, axis=1, keepdims=True)
            b2 /= np.linalg.norm(b2, axis=1, keepdims=True)
            R, inl = rotation_from_bearings(b1, b2, self.rng)
            if R is not None:
                # b2 = R b1: R maps previous camera coordinates to current ones
                T_est = self.T_world_camera.copy()
                T_est[:3, :3] = self.T_world_camera[:3, :3] @ R.T
                T_est[:3, 3] = T_world_camera_pred[:3, 3]
                rotation_only, n_inl = True, int(inl.sum())
        self.prev = g
        if T_est is not None:
            self.T_world_camera = T_est
        else:
            self.T_world_camera = T_world_camera_pred.copy()
        if len(self.pts) < p.redetect_below:
            self._replenish(g, None if self._map_anchored(render_provider) else depth_provider)
        due_next = self._anchor_due(1.0) or T_est is None or self._few_inliers(n_inl)
        self._prefetch(due_next)
        return VoResult(
            T_est,
            rotation_only,
            len(self.pts),
            n_inl,
            rms,
            sigma,
            anchored,
            reanchored=anchored and self._reanchored,
            heading_img=None if rotation_only else heading_img,
        )

    def _prefetch(self, due_next: bool) -> None:
        """Asynchronous anchors: when the next frame will want an anchor, ask for its render now (at
        this frame's pose), so it is there when that frame comes — an anchor can then be tried on
        every frame, as with a synchronous renderer, one frame's motion late."""
        if (
            due_next
            and self.asynchronous
            and self.T_world_camera is not None
            and not self.render_outstanding
            and self._delivered is None
            and self.render_wanted is None
        ):
            self.render_wanted = self.T_world_camera.copy()

    def _anchor_due(self, frames_ahead: float) -> bool:
        """An anchor is due at this frame (``frames_ahead`` 0) or the next one (1): ``anchor_period_s``
        since the last one by the frame times (a tenth of a frame's jitter allowed), or
        ``anchor_every`` frames when frames carry no time."""
        p = self.params
        if self._frame_t_s is None:
            return self._since_anchor + frames_ahead >= p.anchor_every
        t = self._frame_t_s + frames_ahead * self._frame_dt_s
        return t - self._anchor_t_s >= p.anchor_period_s - 0.1 * self._frame_dt_s

    def _few_inliers(self, n_inl: int) -> bool:
        """PnP kept too few inliers: under ``anchor_below_inliers`` and under ``anchor_inlier_drop`` of
        what the last anchor left (an anchor at ``anchor_period_s`` still comes)."""
        p = self.params
        return n_inl < min(p.anchor_below_inliers, p.anchor_inlier_drop * self._anchor_inliers)

    def _map_anchored(self, render_provider: RenderProvider | None) -> bool:
        """The pose is anchored on renders of the map (synchronous provider or asynchronous)."""
        return render_provider is not None or self.asynchronous

    def _anchor_jump(self, sigma_pred_m: float | None) -> float:
        """How far an anchor may move the pose: min(anchor_max_jump_m, 5σ + 8 cm) of the filter's σ."""
        jump = self.params.anchor_max_jump_m
        if sigma_pred_m is not None and math.isfinite(sigma_pred_m):
            jump = min(jump, 5.0 * sigma_pred_m + 0.08)
        return jump

    def forget_3d(self) -> None:
        """Drop every track's 3-D point (they came through a pose now known to be wrong): the next
        step anchors on the map from the new prediction; 2-D tracks stay for the rotation."""
        self.X[:] = np.nan
        self._since_anchor = 10**6

    def _anchor(
        self, g: U8, view: RenderedView, T_ref: F64, max_jump_m: float | None = None
    ) -> tuple[F64, F32, F64, int, float, float] | None:
        """Map-anchored pose of the live image ``g``: (T_world_camera, live pixels, map points,
        inliers, rms px, σ m) of the inliers, or None when the rendered view does not give a pose
        that passes the gates. ``view`` may have been rendered at another pose than the estimate
        ``T_ref`` (an asynchronous render for an earlier frame): its features' map points come
        through the pose it was rendered at, the search for them starts where ``T_ref`` projects them."""
        p = self.params
        rgb_r, depth_r, T_render = view.color, view.depth_m, view.T_world_camera
        h, w = g.shape
        gr = to_gray(np.asarray(rgb_r, dtype=np.uint8))
        if gr.shape != g.shape:
            gr = np.asarray(cv2.resize(gr, (w, h), interpolation=cv2.INTER_AREA), np.uint8)
        d = self._scaled_depth(np.asarray(depth_r, np.float32), g.shape)
        valid = np.isfinite(d) & (d > 0)
        if valid.mean() < 0.05:
            log.debug("anchor: rendered view %.0f %% empty", 100 * (1 - valid.mean()))
            return None
        # features away from the render's borders and depth edges, where the depth is smooth
        k = np.ones((7, 7), np.uint8)
        dz = np.where(valid, d, 0).astype(np.float32)
        dmax = cv2.dilate(dz, k)
        dmin = cv2.erode(np.where(valid, d, 1e6).astype(np.float32), k)
        smooth = valid & (dmax - dmin < 0.04 * dz + 0.01)
        mask = smooth.astype(np.uint8) * 255
        mask[:8, :] = 0
        mask[-8:, :] = 0
        mask[:, :8] = 0
        mask[:, -8:] = 0
        c = cv2.goodFeaturesToTrack(
            gr,
            maxCorners=p.anchor_max_features,
            qualityLevel=p.anchor_quality,
            minDistance=p.anchor_min_dist_px,
            mask=mask,
        )
        if c is None or len(c) < p.anchor_min_inliers:
            log.debug("anchor: %d features in the rendered view", 0 if c is None else len(c))
            return None
        pr = c.reshape(-1, 2).astype(np.float32)
        # exact map points: the rendered depth (bilinear: the surface is smooth there) through the
        # render pose
        z = cv2.remap(dz, pr[:, 0].reshape(-1, 1), pr[:, 1].reshape(-1, 1), cv2.INTER_LINEAR).ravel()
        Kinv = np.linalg.inv(self.K)
        rays = np.c_[pr.astype(np.float64), np.ones(len(pr))] @ Kinv.T
        Xc = rays * z[:, None]
        X = Xc @ T_render[:3, :3].T + T_render[:3, 3]
        okz = z > 0.05
        pr, X = pr[okz], X[okz]
        # where the live image should show them: through the estimate (the render pose itself when
        # the view was rendered for this frame)
        if T_render is T_ref or np.array_equal(T_render, T_ref):
            at = pr
        else:
            at_f, zg0 = project(X, self.K, T_ref)
            keep = (zg0 > 0.05) & np.isfinite(at_f).all(axis=1)
            pr, X, at = pr[keep], X[keep], at_f[keep].astype(np.float32)
        live = g
        if p.anchor_blur_sigma_px > 0:
            live = np.asarray(cv2.GaussianBlur(g, (0, 0), p.anchor_blur_sigma_px), np.uint8)
        # coarse: half resolution, ± 2·search px at full resolution; a first pose ...
        gr2 = np.asarray(cv2.pyrDown(gr), np.uint8)
        live2 = np.asarray(cv2.pyrDown(live), np.uint8)
        pr2 = ((pr - 0.5) / 2).astype(np.float32)
        at2 = ((at - 0.5) / 2).astype(np.float32)
        c2, ok2 = ncc_match(
            gr2,
            live2,
            pr2,
            max(3, p.anchor_patch_half_px - 2),
            p.anchor_search_px,
            p.anchor_min_ncc - 0.1,
            None if at is pr else at2,
        )
        if ok2.sum() < p.anchor_min_inliers:
            log.debug("anchor: %d of %d features associated (coarse)", ok2.sum(), len(ok2))
            return None
        T1, n1, _rms1, _inl1 = self._pnp(X[ok2], (c2[ok2] * 2 + 0.5).astype(np.float32), T_ref, 2 * p.ransac_px)
        if T1 is None:
            log.debug("anchor: coarse PnP failed on %d pairs", ok2.sum())
            return None
        # ... fine: full resolution around the coarse pose's reprojections
        guess, zg = project(X, self.K, T1)
        guess[zg <= 0.05] = np.nan
        nxt, good = ncc_match(
            gr,
            live,
            pr,
            p.anchor_patch_half_px,
            p.anchor_fine_search_px,
            p.anchor_min_ncc,
            guess.astype(np.float32),
            unique=False,
        )
        if good.sum() < p.anchor_min_inliers:
            log.debug("anchor: %d of %d features associated with the live image", good.sum(), len(good))
            return None
        uv, X = nxt[good].astype(np.float32), X[good]
        T, n_inl, rms, inl = self._pnp(X, uv, T1)
        if T is None:
            log.debug("anchor: PnP failed on %d pairs", len(X))
            return None
        ratio = n_inl / len(X)
        ang = geometry.rotation_angle(T[:3, :3].T @ T_ref[:3, :3])
        jump = float(np.linalg.norm(T[:3, 3] - T_ref[:3, 3]))
        passes = n_inl >= p.anchor_min_inliers and ratio >= p.anchor_min_inlier_ratio and rms <= p.anchor_max_rms_px
        limit = p.anchor_max_jump_m if max_jump_m is None else max_jump_m
        if not passes or jump > limit or ang > p.anchor_max_jump_rad:
            log.debug(
                "anchor refused: %d inliers (%.2f), rms %.2f px, jump %.3f m %.3f rad", n_inl, ratio, rms, jump, ang
            )
            if not (passes and ang <= p.anchor_max_jump_rad and jump <= p.anchor_max_jump_m):
                return None
            if not (n_inl >= p.anchor_agree_min_inliers and self._agreeing(T[:3, 3] - T_ref[:3, 3])):
                return None
            log.info(
                "anchor taken against the estimate: %d anchors agree on a %.3f m correction", p.anchor_agree_n, jump
            )
            self._refused.clear()
            self._reanchored = True
            self.n_reanchored += 1
        if not self._reanchored:
            self._refused.clear()  # an anchor within the estimate's reach: it was not wrong
        depth = np.linalg.norm(X[inl] - T[:3, 3], axis=1)
        zmed = float(np.median(depth))
        sigma = max(0.004 * max(1.0, 80.0 / n_inl), rms / self.K[0, 0] * zmed / math.sqrt(max(1, n_inl)) * 3.0)
        return T, uv[inl], X[inl], n_inl, rms, sigma

    def _agreeing(self, correction_m: F64) -> bool:
        """Record an anchor refused for its jump alone; True when the last ``anchor_agree_n`` of them
        (within ``anchor_agree_window_s``, or as many frames at 15 fps without frame times) agree."""
        p = self.params
        now = self._frame_t_s if self._frame_t_s is not None else self._frames / 15.0
        self._refused = [(t, c) for t, c in self._refused if now - t <= p.anchor_agree_window_s]
        self._refused.append((now, correction_m.copy()))
        if len(self._refused) < p.anchor_agree_n:
            return False
        last = np.array([c for _t, c in self._refused[-p.anchor_agree_n :]])
        return bool(np.all(np.linalg.norm(last - last.mean(axis=0), axis=1) <= p.anchor_agree_m))

    def _pnp(
        self, X: F64, uv: F32, T_pred: F64, ransac_px: float | None = None
    ) -> tuple[F64 | None, int, float, npt.NDArray[np.bool_]]:
        p = self.params
        T_cw = geometry.inv_T(T_pred)
        rvec0, _ = cv2.Rodrigues(T_cw[:3, :3])
        tvec0 = T_cw[:3, 3].reshape(3, 1).copy()
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            X.astype(np.float64),
            uv.astype(np.float64),
            self.K,
            None,
            rvec0.copy(),
            tvec0.copy(),
            useExtrinsicGuess=True,
            iterationsCount=60,
            reprojectionError=p.ransac_px if ransac_px is None else ransac_px,
            confidence=0.99,
            flags=cv2.SOLVEPNP_ITERATIVE,
        )
        mask = np.zeros(len(X), bool)
        if not ok or inliers is None or len(inliers) < p.min_pnp:
            return None, 0, math.nan, mask
        mask[inliers.ravel()] = True
        rvec, tvec = cv2.solvePnPRefineLM(X[mask], uv[mask].astype(np.float64), self.K, None, rvec, tvec)
        R, _ = cv2.Rodrigues(rvec)
        T_cw_est = geometry.make_T(np.asarray(R, dtype=np.float64), np.asarray(tvec).ravel())
        T = geometry.inv_T(T_cw_est)
        heading_img: tuple[float, float] | None = None
        if self.gravity_camera is not None or self.heading_camera is not None:
            T, psi_img, var_img = refine_pose(
                X[mask].astype(np.float64),
                uv[mask].astype(np.float64),
                self.K,
                T,
                self.gravity_camera,
                p.tilt_sigma_px,
                p.tilt_sigma_rad,
                self.heading_camera,
            )
            heading_img = (psi_img, var_img)
        if np.linalg.norm(T[:3, 3] - T_pred[:3, 3]) > p.max_jump_m:
            return None, 0, math.nan, np.zeros(len(X), bool)
        if self.height_camera_m is not None and abs(float(T[2, 3]) - self.height_camera_m) > p.height_gate_m:
            self.height_refusals += 1
            log.debug("PnP pose refused: camera at %.3f m, its height reading %.3f m", T[2, 3], self.height_camera_m)
            return None, 0, math.nan, np.zeros(len(X), bool)
        proj, _ = project(X[mask], self.K, T)
        rms = float(np.sqrt(np.mean(np.sum((proj - uv[mask]) ** 2, axis=1))))
        self.heading_img = heading_img
        return T, int(mask.sum()), rms, mask

    def _replenish(self, g: U8, depth_provider: DepthProvider | None) -> None:
        new = self._detect(g, "short", self.pts, self.params.max_short)
        if len(new) == 0 or self.T_world_camera is None:
            return
        X_new = np.full((len(new), 3), np.nan)
        if depth_provider is not None:
            d = depth_provider(self.T_world_camera)
            if d is not None:
                X_new = backproject(new, self._scaled_depth(d, g.shape), self.K, self.T_world_camera)
        self.pts = np.vstack([self.pts, new]).astype(np.float32)
        self.X = np.vstack([self.X, X_new])
        self.long = np.r_[self.long, np.zeros(len(new), bool)]
