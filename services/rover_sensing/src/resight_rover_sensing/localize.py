"""The rover's pose estimate: wheel odometry dead reckoning, corrected by relocalization (pure).

- :meth:`RoverLocalizer.on_odometry` chains the odometry increments onto the estimate
  (``T_est ← T_est · T_odom_prev⁻¹ · T_odom``), so a correction is never undone by the next
  odometry message.
- :meth:`RoverLocalizer.on_keyframe` relocalizes a keyframe against the map (render at the claimed
  camera pose, SIFT, PnP: :meth:`~RoverLocalizer.relocalize`, which reads no estimate and may run on
  another thread while odometry goes on), applies (:meth:`~RoverLocalizer.apply_keyframe`) an
  accepted correction (planar: the base stays on the floor, so
  only x, y and yaw change) and decides whether the keyframe is fused into the map: after an
  accepted correction, or when the claimed view is mostly new territory (the map covers less than
  ``new_area_ratio`` of it), never after a refused correction over known ground (that would
  smear a drifted pose into the map).
- :func:`keyframe_due` is the selection rule: travelled distance or turned angle since the last
  keyframe.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from resight.geometry import inv_T, make_T, rot_z, yaw_of
from resight.relocalize import F64, Relocalizer, RelocResult, pose_delta
from resight.render import View
from resight.v1 import common_pb2


def keyframe_due(T_last: F64 | None, T_now: F64, min_distance_m: float, min_angle_rad: float) -> bool:
    """True for the first frame and whenever the base moved ``min_distance_m`` or turned ``min_angle_rad``."""
    if T_last is None:
        return True
    d, a = pose_delta(T_last, T_now)
    return d >= min_distance_m or a >= min_angle_rad


def planar(T_world_base: F64) -> F64:
    """The floor-bound version of a base pose: x, y, yaw kept; z, roll, pitch zero."""
    out: F64 = make_T(rot_z(yaw_of(T_world_base)), (T_world_base[0, 3], T_world_base[1, 3], 0.0))
    return out


@dataclass
class KeyframeDecision:
    T_world_base: F64  # estimate after this keyframe
    T_world_camera: F64
    fuse: bool  # integrate the keyframe into the map at T_world_camera
    reloc: RelocResult | None  # None when there was no map to relocalize against
    correction_m: float = 0.0
    correction_rad: float = 0.0


class RoverLocalizer:
    def __init__(
        self,
        T_base_camera: F64,
        T_world_base0: F64 | None = None,
        *,
        relocalizer: Relocalizer | None = None,
        planar_base: bool = True,
        new_area_ratio: float = 0.5,
    ) -> None:
        self.T_base_camera = np.asarray(T_base_camera, np.float64)
        self.T_world_base = np.eye(4) if T_world_base0 is None else np.asarray(T_world_base0, np.float64)
        self._T_odom_prev: F64 | None = None
        self.relocalizer = relocalizer or Relocalizer()
        self.planar_base = planar_base
        self.new_area_ratio = new_area_ratio
        self.corrections = 0

    @property
    def T_world_camera(self) -> F64:
        out: F64 = self.T_world_base @ self.T_base_camera
        return out

    def reset(self, T_world_base: F64) -> None:
        """Start the estimate at a known pose (the next odometry message becomes the reference)."""
        self.T_world_base = np.asarray(T_world_base, np.float64).copy()
        self._T_odom_prev = None

    def on_odometry(self, T_odom_world_base: F64) -> F64:
        T = np.asarray(T_odom_world_base, np.float64)
        if self._T_odom_prev is not None:
            self.T_world_base = self.T_world_base @ inv_T(self._T_odom_prev) @ T
        self._T_odom_prev = T
        return self.T_world_base

    def on_keyframe(
        self,
        render_fn: Callable[[F64], View] | None,
        rgb: npt.NDArray[np.uint8],
        intr: common_pb2.CameraIntrinsics,
        depth_m: npt.NDArray[np.float32] | None = None,
    ) -> KeyframeDecision:
        """Relocalize one keyframe (``render_fn`` None = empty map) and say whether to fuse it."""
        T_claim = self.T_world_base.copy()
        res = None if render_fn is None else self.relocalize(render_fn, rgb, intr, T_claim, depth_m)
        return self.apply_keyframe(T_claim, res)

    def relocalize(
        self,
        render_fn: Callable[[F64], View],
        rgb: npt.NDArray[np.uint8],
        intr: common_pb2.CameraIntrinsics,
        T_claim_base: F64,
        depth_m: npt.NDArray[np.float32] | None = None,
    ) -> RelocResult:
        """Render-and-compare at the claimed base pose; reads no estimate (may run beside odometry)."""
        return self.relocalizer.relocalize(render_fn, rgb, intr, T_claim_base @ self.T_base_camera, depth_m)

    def apply_keyframe(self, T_claim_base: F64, res: RelocResult | None) -> KeyframeDecision:
        """A keyframe taken at ``T_claim_base`` and its relocalization (None: no map). An accepted correction
        moves the estimate by the same jump, keeping the odometry since the keyframe
        (``T_est ← T_kf · T_claim⁻¹ · T_est``); the decision's poses are the keyframe's own."""
        T_claim_cam = T_claim_base @ self.T_base_camera
        if res is None:
            return KeyframeDecision(T_claim_base, T_claim_cam, True, None)
        if res.accepted:
            T_base = res.T_world_camera @ inv_T(self.T_base_camera)
            if self.planar_base:
                T_base = planar(T_base)
            dm, da = pose_delta(T_claim_base, T_base)
            if np.array_equal(self.T_world_base, T_claim_base):  # no motion since (lock-step): exactly T_base
                self.T_world_base = T_base
            else:
                T_now = T_base @ inv_T(T_claim_base) @ self.T_world_base
                self.T_world_base = planar(T_now) if self.planar_base else T_now
            self.corrections += 1
            return KeyframeDecision(T_base, T_base @ self.T_base_camera, True, res, dm, da)
        fuse = res.coverage < self.new_area_ratio
        return KeyframeDecision(T_claim_base, T_claim_cam, fuse, res)


def yaw_error_rad(T_a: F64, T_b: F64) -> float:
    return abs(math.remainder(yaw_of(T_a) - yaw_of(T_b), 2 * math.pi))
