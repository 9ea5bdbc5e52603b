"""The map store's core: keyframes in, a surfel map out (no I/O).

Rover keyframes (RGB-D) are fused directly. A drone keyframe is a monocular image with its
estimated pose: its depth is rendered from the map at that pose (with a wider hole fill, so
gaps between the rover's surfels get geometry too); colour then updates the surfels it lands on
with ``drone_color_weight`` (the drone's higher, closer view replaces the rover's colour) and the
pixels where the map had no surfel but the fill found a surface become new surfels — what the
rover never saw (paper Fig. 14). First the scene's pose is registered against the map
(:class:`resight.relocalize.Relocalizer`, SIFT between the image and the map rendered at the pose
the drone claims, PnP): a drone's estimate a few centimetres off would otherwise paint the scene's
colours beside their surfels, under the very texture the drone's map anchors match on the way
back. A scene that cannot be registered is fused at its claimed pose, as before.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from resight import camera_model
from resight.geometry import check_intrinsics, image_array, pose_to_T
from resight.relocalize import Relocalizer, RelocConfig, RelocResult
from resight.render import PointMap, render
from resight.render.pointmap import _check_pose
from resight.render.wire import map_answer
from resight.v1 import common_pb2, map_pb2

F64 = npt.NDArray[np.float64]
log = logging.getLogger(__name__)

# a drone scene's registration: no live depth (no ICP); a claimed pose more than 30 cm / 10° off is
# not the drone's estimate being off, it is the wrong place
DRONE_RELOC = RelocConfig(icp_iters=0, min_inliers=20, max_jump_m=0.3, max_jump_rad=math.radians(10.0))


MAX_QUERY_PIXELS = 16_000_000  # a visible-points query's view: 52 views of 640 x 480 (the renderer's budget)


@dataclass
class Decoded:
    keyframe_id: str
    source: int
    rgb: npt.NDArray[np.uint8]
    depth_m: npt.NDArray[np.float32] | None
    intr: common_pb2.CameraIntrinsics
    T_world_camera: F64
    # the pixels that saw the world (None: all); a distorting lens's rectified image has none at its rim
    valid: npt.NDArray[np.bool_] | None = None


def decode_keyframe(kf: map_pb2.MapKeyframe) -> Decoded:
    """Arrays of a keyframe, or ValueError naming the bad field."""
    if not kf.keyframe_id:
        raise ValueError("keyframe_id is empty")
    if not kf.HasField("intrinsics"):
        raise ValueError("intrinsics missing")
    try:
        check_intrinsics(kf.intrinsics)
    except ValueError as exc:
        raise ValueError(f"intrinsics: {exc}") from None
    if not kf.HasField("T_world_camera"):
        raise ValueError("T_world_camera missing")
    try:
        T = pose_to_T(kf.T_world_camera)
        _check_pose(T)
    except ValueError as exc:
        raise ValueError(f"T_world_camera: {exc}") from None
    w, h = kf.intrinsics.width, kf.intrinsics.height
    if kf.color.encoding not in ("rgb8", "jpeg", "png"):
        raise ValueError(f"color encoding {kf.color.encoding!r}: use rgb8, jpeg or png")
    try:
        rgb = np.asarray(image_array(kf.color))
    except ValueError as exc:
        raise ValueError(f"color: {exc}") from None
    if rgb.shape != (h, w, 3) or rgb.dtype != np.uint8:
        raise ValueError(f"color is {rgb.shape} {rgb.dtype}, intrinsics say {w}x{h} rgb8")
    depth = None
    if kf.depth.data:
        if kf.depth.encoding not in ("16UC1", "png"):
            raise ValueError(f"depth encoding {kf.depth.encoding!r}: use 16UC1 (or 16-bit png)")
        try:
            raw = np.asarray(image_array(kf.depth))
        except ValueError as exc:
            raise ValueError(f"depth: {exc}") from None
        if raw.dtype != np.uint16 or raw.shape != (h, w):
            raise ValueError(f"depth is {raw.shape} {raw.dtype}, intrinsics say {w}x{h} 16-bit")
        if not 1e-3 <= kf.depth_scale <= 1e9:  # units a metre: 5e-324 passed '> 0' and made every depth infinite
            raise ValueError(f"depth_scale must be 1e-3..1e9 units a metre, got {kf.depth_scale}")
        depth = (raw.astype(np.float32) / np.float32(kf.depth_scale)).astype(np.float32)
    elif kf.source != map_pb2.MapKeyframe.SOURCE_DRONE:
        raise ValueError("a rover keyframe needs depth (only drone scenes may come without)")
    intr = kf.intrinsics
    if camera_model.is_distorted(intr):
        # a distorting lens's image (a drone's scene, by default the Tello's plumb_bob) onto its pinhole:
        # the surfels are coloured, and new ones placed, through the pinhole the map is rendered with
        # (painted as it came, the published Tello lens put the scene's colours up to 8 px, 1.6 px in the
        # median, from their surfels, with the drone's weight, and the VO anchored on that paint)
        try:
            u = camera_model.Undistorter(intr)
        except ValueError as exc:
            raise ValueError(f"intrinsics: {exc}") from None
        rgb, intr, valid = u.image(rgb), u.pinhole, u.valid()
        depth = None if depth is None else u.depth(depth)  # 0 (no depth) where the lens saw nothing
        return Decoded(kf.keyframe_id, int(kf.source), rgb, depth, intr, T, valid)
    return Decoded(kf.keyframe_id, int(kf.source), rgb, depth, intr, T)


class MapBuilder:
    """Holds the surfel map and fuses decoded keyframes into it."""

    def __init__(
        self,
        voxel_m: float = 0.01,
        max_depth_m: float = 6.0,
        drone_color_weight: float = 64.0,
        drone_fill_px: int = 4,
        register_drone: bool = True,
    ) -> None:
        self.voxel_m = voxel_m
        self.max_depth_m = max_depth_m
        self.drone_color_weight = drone_color_weight
        self.drone_fill_px = drone_fill_px
        self.register_drone = register_drone
        self._reloc: Relocalizer | None = None
        self.drone_registered = 0  # drone scenes fused at their registered pose ...
        self.drone_unregistered = 0  # ... and at the pose they claimed (registration refused)
        self.last_registration: RelocResult | None = None
        self.map = PointMap(voxel_m=voxel_m)
        self.rover_keyframes = 0
        self.drone_keyframes = 0
        self.integrated: set[str] = set()

    def reset(self) -> None:
        # the version keeps counting up across rebuilds, so a copy can tell that the map changed
        self.map = PointMap(voxel_m=self.voxel_m, version=self.map.version + 1)
        self.rover_keyframes = self.drone_keyframes = 0
        self.integrated = set()

    def add(self, d: Decoded) -> int:
        """Fuse one keyframe (once: a keyframe id already fused is skipped); returns new surfels."""
        if d.keyframe_id in self.integrated:
            return 0
        self.integrated.add(d.keyframe_id)
        if d.depth_m is not None:
            self.rover_keyframes += d.source != map_pb2.MapKeyframe.SOURCE_DRONE
            self.drone_keyframes += d.source == map_pb2.MapKeyframe.SOURCE_DRONE
            return self.map.integrate(d.rgb, d.depth_m, d.intr, d.T_world_camera, max_depth_m=self.max_depth_m)
        self.drone_keyframes += 1
        if len(self.map) == 0:
            return 0
        T = self._registered(d)
        v = render(self.map, T, d.intr, want={"depth", "ids"}, hole_fill=self.drone_fill_px)
        depth = v.depth_m if d.valid is None else np.where(d.valid, v.depth_m, np.float32(0.0))
        # colour the surfels the drone sees (their geometry untouched); pixels where the wider fill
        # found a surface but no surfel was drawn become new surfels with the drone's colour
        return self.map.integrate(
            d.rgb,
            depth,
            d.intr,
            T,
            max_depth_m=self.max_depth_m,
            color_only_weight=self.drone_color_weight,
        )

    def _registered(self, d: Decoded) -> F64:
        """The drone scene's pose registered against the map, or the pose it claims when that fails."""
        if not self.register_drone:
            return d.T_world_camera
        if self._reloc is None:
            self._reloc = Relocalizer(DRONE_RELOC)
        res = self._reloc.relocalize(lambda T: render(self.map, T, d.intr), d.rgb, d.intr, d.T_world_camera)
        self.last_registration = res
        if res.accepted:
            self.drone_registered += 1
            log.info(
                "drone scene %s registered: moved %.1f cm / %.2f° (%d inliers, %.2f px)",
                d.keyframe_id,
                100 * res.jump_m,
                math.degrees(res.jump_rad),
                res.inliers,
                res.rms_px,
            )
            return res.T_world_camera
        self.drone_unregistered += 1
        log.warning("drone scene %s fused at the pose it claims: not registered (%s)", d.keyframe_id, res.reason)
        return d.T_world_camera

    def stats(self) -> map_pb2.MapStats:
        lo, hi = self.map.bounds()
        return map_pb2.MapStats(
            keyframes=self.rover_keyframes + self.drone_keyframes,
            rover_keyframes=self.rover_keyframes,
            drone_keyframes=self.drone_keyframes,
            points=len(self.map),
            map_version=self.map.version,
            min_corner_m=common_pb2.Vec3(x=lo[0], y=lo[1], z=lo[2]),
            max_corner_m=common_pb2.Vec3(x=hi[0], y=hi[1], z=hi[2]),
            voxel_m=self.voxel_m,
        )

    def answer(self, q: map_pb2.MapQuery) -> map_pb2.MapAnswer:
        """Answer a MapQuery; ValueError names a bad query."""
        m = self.map
        if q.kind == map_pb2.MapQuery.KIND_STATS:
            return map_pb2.MapAnswer(stats=self.stats())
        if q.kind == map_pb2.MapQuery.KIND_VISIBLE_POINTS:
            check_intrinsics(q.intrinsics)
            if q.intrinsics.width * q.intrinsics.height > MAX_QUERY_PIXELS:  # 8192 x 8192 passes the check above
                w, h = q.intrinsics.width, q.intrinsics.height
                raise ValueError(f"visible points asked at {w}x{h}: at most {MAX_QUERY_PIXELS} pixels")
            T = pose_to_T(q.T_world_camera)
            _check_pose(T)
            v = render(m, T, q.intrinsics, want={"depth", "ids"}, hole_fill=0)
            idx: npt.NDArray[np.int64] = np.unique(v.point_ids[v.point_ids >= 0]).astype(np.int64)
        elif q.kind == map_pb2.MapQuery.KIND_REGION:
            lo = np.array([q.min_corner_m.x, q.min_corner_m.y, q.min_corner_m.z])
            hi = np.array([q.max_corner_m.x, q.max_corner_m.y, q.max_corner_m.z])
            if not (np.isfinite(lo).all() and np.isfinite(hi).all()) or np.any(lo > hi):
                raise ValueError(f"region corners must be finite with min <= max (got {lo}, {hi})")
            idx = m.region(lo, hi).astype(np.int64)
        else:
            raise ValueError(f"unknown query kind {q.kind}")
        if q.max_points and idx.size > q.max_points:
            idx = idx[np.linspace(0, idx.size - 1, q.max_points).astype(np.int64)]
        return map_answer(m, idx, self.stats(), q.want_surfels)
