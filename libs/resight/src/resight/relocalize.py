"""Render-and-compare relocalization (paper Fig. 5), pure: arrays in, a verdict out.

1. Render the map at the pose the odometry claims.
2. SIFT (after a Gaussian blur of both images) on the rendered view (where it has depth) and on
   the live image; Lowe ratio test plus a mutual-best check.
3. Lift the rendered keypoints to 3-D through the rendered depth.
4. ``solvePnPRansac`` of the live keypoints against those 3-D points, then Levenberg–Marquardt
   on the inliers; repeat once from the new estimate (a re-render closer to the live view
   matches more and better).
5. Accept only if the inliers are many enough and a large enough share of the matches, the
   reprojection error is small, and the jump from the claimed pose is plausible.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt

from resight.geometry import K_of, inv_T, make_T, rotation_angle
from resight.render import View, lift
from resight.v1 import common_pb2

F64 = npt.NDArray[np.float64]
RenderFn = Callable[[F64], View]


@dataclass(frozen=True)
class RelocConfig:
    n_features: int = 2500
    blur_sigma_px: float = 2.0  # both images are blurred first: a splatted render has per-surfel
    contrast_threshold: float = 0.01  # colour noise at the finest scale that live images lack
    ratio: float = 0.8  # Lowe ratio test
    reproj_px: float = 2.0  # RANSAC inlier threshold
    ransac_iters: int = 500
    rounds: int = 2  # render → match → PnP rounds
    min_inliers: int = 12
    min_inlier_ratio: float = 0.3
    max_rms_px: float = 1.5
    max_jump_m: float = 0.5  # a correction larger than this is refused
    max_jump_rad: float = math.radians(25.0)
    icp_iters: int = 4  # point-to-plane refinement with live depth (0 = off)
    icp_min_pairs: int = 500
    icp_max_step_m: float = 0.05  # ICP may move the PnP pose at most this much
    icp_max_step_rad: float = math.radians(3.0)


@dataclass
class RelocResult:
    accepted: bool
    T_world_camera: F64  # corrected pose when accepted, else the claimed one
    T_claimed: F64
    inliers: int = 0
    matches: int = 0
    rms_px: float = float("nan")
    jump_m: float = 0.0
    jump_rad: float = 0.0
    reason: str = ""
    coverage: float = 0.0  # valid_ratio of the render at the claimed pose
    rounds: list[dict[str, float]] = field(default_factory=list)


def pose_delta(T_a: F64, T_b: F64) -> tuple[float, float]:
    """(translation m, rotation rad) between two poses."""
    D = inv_T(T_a) @ T_b
    ang = rotation_angle(D)
    return float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])), ang


def _gray(rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    return np.asarray(cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY))


class Relocalizer:
    """Holds a SIFT detector and a matcher; :meth:`relocalize` is pure in its inputs."""

    def __init__(self, config: RelocConfig | None = None) -> None:
        self.config = config or RelocConfig()
        self._sift = cv2.SIFT_create(  # type: ignore[attr-defined]
            nfeatures=self.config.n_features, contrastThreshold=self.config.contrast_threshold
        )
        self._matcher = cv2.BFMatcher(cv2.NORM_L2)

    def features(
        self, rgb: npt.NDArray[np.uint8], mask: npt.NDArray[np.uint8] | None = None
    ) -> tuple[F64, npt.NDArray[np.float32] | None]:
        g = _gray(rgb)
        if self.config.blur_sigma_px > 0:
            g = np.asarray(cv2.GaussianBlur(g, (0, 0), self.config.blur_sigma_px), np.uint8)
        kps, desc = self._sift.detectAndCompute(g, mask)
        pts = np.array([k.pt for k in kps], np.float64).reshape(-1, 2)
        return pts, desc

    def match(self, d_live: npt.NDArray[np.float32], d_ren: npt.NDArray[np.float32]) -> list[tuple[int, int]]:
        """(live index, rendered index) pairs passing the ratio test and a mutual-best check."""
        if d_live is None or d_ren is None or len(d_live) < 2 or len(d_ren) < 2:
            return []
        fwd = self._matcher.knnMatch(d_live, d_ren, k=2)
        back = {m.queryIdx: m.trainIdx for m in self._matcher.match(d_ren, d_live)}
        out = []
        for pair in fwd:
            if len(pair) < 2:
                continue
            a, b = pair
            if a.distance < self.config.ratio * b.distance and back.get(a.trainIdx) == a.queryIdx:
                out.append((a.queryIdx, a.trainIdx))
        return out

    def relocalize(
        self,
        render_fn: RenderFn,
        live_rgb: npt.NDArray[np.uint8],
        intr: common_pb2.CameraIntrinsics,
        T_claimed: F64,
        live_depth_m: npt.NDArray[np.float32] | None = None,
    ) -> RelocResult:
        """Relocalize; with ``live_depth_m`` (an RGB-D camera) an accepted PnP pose is refined by
        projective point-to-plane ICP of the live depth against the rendered depth."""
        cfg = self.config
        K = K_of(intr)
        T_claimed = np.asarray(T_claimed, np.float64)
        live_pts, live_desc = self.features(live_rgb)
        res = RelocResult(False, T_claimed, T_claimed)
        T = T_claimed
        for k in range(cfg.rounds):
            view = render_fn(T)
            if k == 0:
                res.coverage = view.valid_ratio
            mask = np.asarray(cv2.erode((view.depth_m > 0).astype(np.uint8) * 255, np.ones((5, 5), np.uint8)), np.uint8)
            ren_pts, ren_desc = self.features(view.color, mask)
            pairs = self.match(live_desc, ren_desc)  # type: ignore[arg-type]
            if len(pairs) < 6:
                res.reason = f"only {len(pairs)} matches between the live and the rendered image"
                break
            li = np.array([p[0] for p in pairs])
            ri = np.array([p[1] for p in pairs])
            X, ok = lift(view, intr, ren_pts[ri])
            li, X = li[ok], X[ok]
            if len(li) < 6:
                res.reason = f"only {len(li)} matches have rendered depth"
                break
            Tcw = inv_T(T)
            rvec0, _ = cv2.Rodrigues(Tcw[:3, :3])
            found, rvec, tvec, inl = cv2.solvePnPRansac(
                X.astype(np.float64),
                live_pts[li].astype(np.float64),
                K,
                None,
                rvec=rvec0.copy(),
                tvec=Tcw[:3, 3].reshape(3, 1).copy(),
                useExtrinsicGuess=True,
                iterationsCount=cfg.ransac_iters,
                reprojectionError=cfg.reproj_px,
                confidence=0.999,
                flags=cv2.SOLVEPNP_ITERATIVE,
            )
            if not found or inl is None or len(inl) < 6:
                res.reason = f"PnP RANSAC found no consistent pose ({len(li)} matches)"
                res.matches = len(li)
                break
            inl = inl.reshape(-1)
            rvec, tvec = cv2.solvePnPRefineLM(X[inl], live_pts[li][inl], K, None, rvec, tvec)
            proj, _ = cv2.projectPoints(X[inl], rvec, tvec, K, None)
            rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - live_pts[li][inl]) ** 2, axis=1))))
            R, _ = cv2.Rodrigues(rvec)
            T = inv_T(make_T(np.asarray(R, np.float64), tvec.reshape(3)))
            res.matches, res.inliers, res.rms_px = len(li), len(inl), rms
            res.rounds.append({"matches": float(len(li)), "inliers": float(len(inl)), "rms_px": rms})
        else:
            res.reason = ""
        if res.reason:
            return res
        res.jump_m, res.jump_rad = pose_delta(T_claimed, T)
        if res.inliers < cfg.min_inliers:
            res.reason = f"{res.inliers} inliers < {cfg.min_inliers}"
        elif res.inliers < cfg.min_inlier_ratio * res.matches:
            res.reason = f"inlier share {res.inliers}/{res.matches} below {cfg.min_inlier_ratio:.0%}"
        elif res.rms_px > cfg.max_rms_px:
            res.reason = f"reprojection rms {res.rms_px:.2f} px > {cfg.max_rms_px}"
        elif res.jump_m > cfg.max_jump_m or res.jump_rad > cfg.max_jump_rad:
            res.reason = (
                f"jump {res.jump_m:.3f} m / {math.degrees(res.jump_rad):.1f} deg exceeds "
                f"{cfg.max_jump_m} m / {math.degrees(cfg.max_jump_rad):.0f} deg"
            )
        else:
            if live_depth_m is not None and cfg.icp_iters > 0:
                T_icp, n_icp, rms_icp = icp_refine(render_fn, live_depth_m, intr, T, cfg.icp_iters)
                dm, da = pose_delta(T, T_icp)
                icp_ok = n_icp >= cfg.icp_min_pairs and dm <= cfg.icp_max_step_m and da <= cfg.icp_max_step_rad
                res.rounds.append(
                    {
                        "icp_pairs": float(n_icp),
                        "icp_rms_m": rms_icp,
                        "icp_step_m": dm,
                        "icp_step_rad": da,
                        "icp_used": float(icp_ok),
                    }
                )
                if icp_ok:
                    T = T_icp
                    res.jump_m, res.jump_rad = pose_delta(T_claimed, T)
            res.accepted = True
            res.T_world_camera = T
        return res


def icp_refine(
    render_fn: RenderFn,
    live_depth_m: npt.NDArray[np.float32],
    intr: common_pb2.CameraIntrinsics,
    T_world_camera: F64,
    iters: int = 4,
    step_px: int = 4,
    max_residual_m: float = 0.05,
) -> tuple[F64, int, float]:
    """Projective point-to-plane ICP: (refined T_world_camera, pairs used, rms residual m).

    Each iteration renders at the current estimate, so a live pixel pairs with the same rendered
    pixel; the rendered surface's normals come from its depth image. Solves the linearised
    min Σ (n·(ΔP − q))² for a small camera-frame motion Δ (rotation ω, translation t).
    """
    from resight.render import backproject

    h, w = live_depth_m.shape
    sub = np.zeros((h, w), bool)
    sub[::step_px, ::step_px] = True
    P_all, _, m_live = backproject(np.asarray(live_depth_m, np.float32), intr, max_depth_m=6.0)
    T = np.asarray(T_world_camera, np.float64).copy()
    n_used, rms = 0, float("nan")
    live_idx = np.full((h, w), -1, np.int64)
    live_idx[m_live] = np.arange(int(m_live.sum()))
    for _ in range(iters):
        view = render_fn(T)
        Q_all, N_all, m_ren = backproject(view.depth_m, intr, max_depth_m=8.0)
        ren_idx = np.full((h, w), -1, np.int64)
        ren_idx[m_ren] = np.arange(int(m_ren.sum()))
        both = sub & m_live & m_ren
        if both.sum() < 50:
            break
        P = P_all[live_idx[both]].astype(np.float64)
        Q = Q_all[ren_idx[both]].astype(np.float64)
        N = N_all[ren_idx[both]].astype(np.float64)
        r = np.einsum("ij,ij->i", N, P - Q)
        keep = np.abs(r) < max_residual_m
        if keep.sum() < 50:
            break
        P, N, r = P[keep], N[keep], r[keep]
        J = np.hstack([np.cross(P, N), N])  # d r / d (ω, t)
        x = np.linalg.solve(J.T @ J + 1e-9 * np.eye(6), -J.T @ r)
        Rd, _ = cv2.Rodrigues(x[:3].reshape(3, 1))
        delta = make_T(np.asarray(Rd, np.float64), x[3:])
        T = T @ delta  # live camera → rendered camera → world
        n_used, rms = int(keep.sum()), float(np.sqrt(np.mean(r**2)))
        if np.linalg.norm(x[3:]) < 1e-4 and np.linalg.norm(x[:3]) < 1e-4:
            break
    return T, n_used, rms
