"""The drone seen by the rover (paper III.B, Fig. 8, eq. 5). Pure: RGB-D frames in, a box and a 3-D
position out.

A classical detector, no weights: three cues are combined, as the paper combines object detection,
the difference image and moving-object detection.

1. **Difference image** against a background model of the rover's view (a running average that only
   learns where nothing moved; the first frames, with the drone still on the deck behind the camera,
   seed it). Depth differences count too: a body in front of the background is nearer.
2. **Moving-object detection**: the difference to the previous frame, dilated, so a moving drone
   lights up even where the background model is stale.
3. **Object model**: each candidate blob is scored by how drone-like it is — a bright, low-saturation
   body (the Tello's white shell) whose pixel size matches a 10 × 9 × 4 cm body at the blob's depth.

The position is eq. (5): x̄ = N_rover · Depth_rover, with N = K⁻¹ (u, v, 1) the ray of the box centre on
the normalised plane and Depth the *smallest valid depth inside the box* (most of the box is not the
drone, Fig. 8), pushed back to the body's centre: the nearest point of a level 9.8 × 9.3 × 4.1 cm box
is Σ halfᵢ |nᵢ| shallower than its centre (n the optical axis in the body frame; ~6 cm seen from the
side, averaged over the unknown yaw).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
from resight import geometry

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]


@dataclass(frozen=True)
class DetectParams:
    body_size_m: float = 0.098  # the drone's largest dimension
    # the Tello's body box (x forward, y left, z up), m: the smallest depth in the box is the
    # nearest point of this box, so the centre is that depth plus the box's support along the
    # optical axis (see ``centre_depth_offset``)
    body_box_m: tuple[float, float, float] = (0.098, 0.093, 0.041)
    diff_threshold: float = 22.0  # grey levels
    depth_diff_m: float = 0.15  # nearer than the background by this much
    motion_threshold: float = 18.0
    background_rate: float = 0.05  # running-average learning rate where nothing moved
    min_area_px: int = 12
    size_tolerance: float = 2.5  # accepted ratio between seen and expected pixel size
    min_score: float = 0.35
    min_depth_m: float = 0.15
    max_depth_m: float = 6.0
    # the background belongs to one camera pose: when the rover has moved more than this since it
    # was learned, it is replaced by the current frame (and nothing is detected in that frame)
    rebase_m: float = 0.02
    rebase_rad: float = math.radians(1.0)
    # a driving rover's frames carry a pose that lags the camera (odometry steps, capture latency),
    # so the background never matches them: the floor and every edge light up. Nothing is detected
    # until the camera's pose has stayed within ``still_m`` / ``still_rad`` for this many frames
    still_frames: int = 8
    still_m: float = 0.003
    still_rad: float = math.radians(0.2)


@dataclass(frozen=True)
class Detection:
    box: tuple[float, float, float, float]  # u_min, v_min, u_max, v_max (pixels)
    depth_m: float  # smallest valid depth inside the box
    position_camera_m: F64
    position_world_m: F64
    score: float


def centre_depth_offset(
    box_m: tuple[float, float, float], axis_world: F64, drone_yaw_rad: float | None = None
) -> float:
    """How much deeper (along the camera's optical axis ``axis_world``, a unit world vector) a level
    box's centre is than its nearest point: Σ halfᵢ |nᵢ| with n the axis in the body frame. Without
    the drone's yaw, the mean over yaw: (2/π)(half_x + half_y)·|n_horizontal| + half_z·|n_z|."""
    hx, hy, hz = (0.5 * b for b in box_m)
    n = np.asarray(axis_world, dtype=np.float64)
    horiz = math.hypot(float(n[0]), float(n[1]))
    if drone_yaw_rad is None:
        return 2.0 / math.pi * (hx + hy) * horiz + hz * abs(float(n[2]))
    c, s = math.cos(drone_yaw_rad), math.sin(drone_yaw_rad)
    nx, ny = c * n[0] + s * n[1], -s * n[0] + c * n[1]
    return float(hx * abs(nx) + hy * abs(ny) + hz * abs(n[2]))


def _valid(depth: F32, p: DetectParams) -> U8:
    """255 where the depth is a measurement the detector trusts (min_depth_m < d < max_depth_m; NaN never)."""
    lo = np.nextafter(np.float32(p.min_depth_m), np.float32(np.inf))
    hi = np.nextafter(np.float32(p.max_depth_m), np.float32(-np.inf))
    return np.asarray(cv2.inRange(depth, float(lo), float(hi)), np.uint8)


_K3 = np.ones((3, 3), np.uint8)
_K5 = np.ones((5, 5), np.uint8)


class DroneDetector:
    """Stateful over a stream of rover frames (background and previous frame)."""

    def __init__(self, K: F64, params: DetectParams | None = None) -> None:
        self.K = K
        self.params = params or DetectParams()
        self.bg: F32 | None = None
        self.bg_depth: F32 | None = None
        self.prev: F32 | None = None
        self.bg_T: F64 | None = None  # the rover camera's pose the background was seen from
        self.rebases = 0
        self.prev_T: F64 | None = None  # the previous frame's camera pose
        self.still = self.params.still_frames  # frames in a row the camera has not moved (still at start)
        self.moving_frames = 0  # frames skipped because the camera moved lately

    def learn_background(self, rgb: U8, depth_m: F32) -> None:
        """Seed / refresh the background with a frame known not to contain the flying drone."""
        g = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
        d = np.nan_to_num(np.asarray(depth_m, np.float32), nan=0.0, posinf=0.0, neginf=0.0)
        if self.bg is None or self.bg_depth is None:
            self.bg, self.bg_depth = g.copy(), d
        else:
            self.bg = 0.5 * self.bg + 0.5 * g
            self.bg_depth = np.where(d > 0, d, self.bg_depth).astype(np.float32)
        self.prev = g

    def _moved(self, T_a: F64, T_b: F64, dist_m: float | None = None, angle_rad: float | None = None) -> bool:
        p = self.params
        ang = geometry.rotation_angle(np.asarray(T_a[:3, :3]).T @ np.asarray(T_b[:3, :3]))
        d_max = p.rebase_m if dist_m is None else dist_m
        a_max = p.rebase_rad if angle_rad is None else angle_rad
        return bool(float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])) > d_max or ang > a_max)

    def detect(
        self, rgb: U8, depth_m: F32, T_world_camera: F64, drone_yaw_rad: float | None = None
    ) -> Detection | None:
        """The drone in one rover frame, or None. ``drone_yaw_rad`` (the tracker's estimate, if
        known) sharpens the nearest-surface → centre compensation."""
        p = self.params
        dz_centre = centre_depth_offset(p.body_box_m, T_world_camera[:3, 2], drone_yaw_rad)
        g = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
        depth = np.ascontiguousarray(depth_m, dtype=np.float32)
        valid = _valid(depth, p)
        T_now = np.asarray(T_world_camera, dtype=np.float64)
        moved = self.prev_T is not None and self._moved(T_now, self.prev_T, p.still_m, p.still_rad)
        self.still = 0 if moved else self.still + 1
        self.prev_T = T_now.copy()
        if self.still < p.still_frames:
            # the rover drives (or has just stopped): the background is re-learned from the first
            # still frames, nothing is detected meanwhile
            self.moving_frames += 1
            if self.bg is not None:  # the background of the old view is gone: a rebase once still
                self.rebases += 1
            self.bg, self.bg_depth, self.prev, self.bg_T = None, None, None, None
            return None
        if self.bg is None or self.bg_depth is None or self.prev is None:
            self.learn_background(rgb, depth)
            self.bg_T = np.asarray(T_world_camera, dtype=np.float64).copy()
            return None
        if self.bg_T is not None and self._moved(T_world_camera, self.bg_T):
            # the rover drove: the old background shows another view; this frame is the new one
            self.bg, self.bg_depth, self.prev = None, None, None
            self.learn_background(rgb, depth)
            self.bg_T = np.asarray(T_world_camera, dtype=np.float64).copy()
            self.rebases += 1
            return None
        if self.bg_T is None:
            self.bg_T = np.asarray(T_world_camera, dtype=np.float64).copy()
        # Masks are uint8 (0 / 255) and the arithmetic is OpenCV's, in place where it can be: a 640 × 480
        # frame costs ~1 ms here instead of ~4 ms of temporary-heavy numpy (the stubs know no scalar
        # second operand of compare, hence the ignores).
        # 1. difference image (colour and depth): brighter / darker than the background, or nearer
        diff = cv2.compare(cv2.absdiff(g, self.bg), p.diff_threshold, cv2.CMP_GT)  # type: ignore[call-overload]
        nearer = cv2.bitwise_and(valid, cv2.compare(depth, self.bg_depth - np.float32(p.depth_diff_m), cv2.CMP_LT))
        # 2. moving-object detection (scores the blobs and keeps the background from learning them)
        moving = cv2.dilate(cv2.compare(cv2.absdiff(g, self.prev), p.motion_threshold, cv2.CMP_GT), _K5)  # type: ignore[call-overload]
        # a candidate differs from the background (in colour or depth); "moving" alone is not one
        cand = cv2.bitwise_or(diff, nearer)
        cand = cv2.dilate(cv2.morphologyEx(cand, cv2.MORPH_OPEN, _K3), _K3)
        # the components of the candidates' bounding box only (a whole empty frame costs 1.4 ms, its
        # usually small box a few µs)
        x0, y0, w0, h0 = cv2.boundingRect(cand)
        n, labels, stats = 0, np.zeros((0, 0), np.int32), np.zeros((0, 5), np.int32)
        if w0 > 0 and h0 > 0:
            found: Any = cv2.connectedComponentsWithStats(cand[y0 : y0 + h0, x0 : x0 + w0], connectivity=8)
            n, labels, stats = int(found[0]), np.asarray(found[1], np.int32), np.asarray(found[2], np.int32)
        best: Detection | None = None
        f = float(self.K[0, 0])
        for i in range(1, n):
            xl, yl, w, h, area = (int(v) for v in stats[i])
            if area < p.min_area_px:
                continue
            x, y = xl + x0, yl + y0
            blob = labels[yl : yl + h, xl : xl + w] == i
            box_valid = (valid[y : y + h, x : x + w] > 0) & blob
            if not box_valid.any():
                continue
            dmin = float(depth[y : y + h, x : x + w][box_valid].min())  # eq. 5: smallest depth
            expected_px = f * p.body_size_m / dmin
            size_px = max(w, h)
            ratio = size_px / expected_px
            if not 1.0 / p.size_tolerance <= ratio <= p.size_tolerance:
                continue
            # and the smaller side no thinner than the body's thinnest dimension seen from there
            # (a sliver of floor or an edge is long and a few pixels thin; the drone is not)
            if min(w, h) * p.size_tolerance < f * min(p.body_box_m) / dmin:
                continue
            hsv = cv2.cvtColor(np.ascontiguousarray(rgb[y : y + h, x : x + w]), cv2.COLOR_RGB2HSV)
            sat = hsv[..., 1][blob].astype(np.float32) / 255.0
            val = hsv[..., 2][blob].astype(np.float32) / 255.0
            white = float(np.mean((val > 0.6) & (sat < 0.25)))
            size_score = math.exp(-abs(math.log(ratio)))
            mov = float(np.mean(moving[y : y + h, x : x + w][blob] > 0))
            score = 0.45 * white + 0.35 * size_score + 0.2 * mov
            if score < p.min_score or (best is not None and score <= best.score):
                continue
            uc, vc = x + (w - 1) / 2.0, y + (h - 1) / 2.0
            N = np.array([(uc - self.K[0, 2]) / self.K[0, 0], (vc - self.K[1, 2]) / self.K[1, 1], 1.0])
            # eq. 5: x̄ = N · Depth, Depth the smallest in the box (the drone's nearest surface)
            # pushed back to the body's centre by the box's support along the optical axis
            Xc = N * (dmin + dz_centre)
            Xw = T_world_camera[:3, :3] @ Xc + T_world_camera[:3, 3]
            best = Detection((float(x), float(y), float(x + w - 1), float(y + h - 1)), dmin, Xc, Xw, score)
        # the background learns (a running average, in place) where nothing moved and nothing differed
        learn = cv2.bitwise_not(cv2.bitwise_or(moving, diff))
        cv2.accumulateWeighted(g, self.bg, p.background_rate, mask=learn)
        self.prev = g
        return best
