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
from resight.geometry import K_of, inv_T, make_T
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
    ang = math.acos(max(-1.0, min(1.0, (np.trace(D[:3, :3]) - 1.0) / 2.0)))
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
    ) -> RelocResult:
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
            res.accepted = True
            res.T_world_camera = T
        return res
