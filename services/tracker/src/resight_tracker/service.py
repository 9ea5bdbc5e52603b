"""The tracker on the bus: per drone, VO + rover detection fused into ``TrackedPose``.

Inputs (per drone ``{id}``, rover ``{rover}``):
- ``resight/drone/{id}/video`` (DroneVideoFrame) → VO, one estimate per frame;
- ``resight/drone/{id}/state`` (DroneState) → roll/pitch for the predicted camera pose;
- ``resight/drone/{id}/cmd_sent`` (DroneCommand, from drone_link) → the locomotion model; a take-off
  triggers the hand-over: the rover's latest RGB-D frame becomes a point map, rendered at the seat
  camera pose with the drone's intrinsics, and its depth gives the first features their 3-D points;
- ``resight/rover/{rover}/rgbd`` (RgbdFrame) → detection of the drone (eq. 5) and the rover's map.

Outputs: ``TrackedPose`` on ``resight/drone/{id}/pose``; ``DroneDetection`` on
``resight/rover/{rover}/detection``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

import numpy as np
import numpy.typing as npt
from resight import geometry
from resight.bus import keys
from resight.bus.node import Node
from resight.v1 import common_pb2, drone_pb2, rover_pb2, tracker_pb2

from resight_tracker.core import DroneTracker, Estimate
from resight_tracker.detect import DroneDetector
from resight_tracker.settings import TrackerSettings

log = logging.getLogger(__name__)

Kind = drone_pb2.DroneCommand.Kind
F64 = npt.NDArray[np.float64]

DIRS = {
    drone_pb2.DroneCommand.DIRECTION_FORWARD: (1.0, 0.0, 0.0),
    drone_pb2.DroneCommand.DIRECTION_BACK: (-1.0, 0.0, 0.0),
    drone_pb2.DroneCommand.DIRECTION_LEFT: (0.0, 1.0, 0.0),
    drone_pb2.DroneCommand.DIRECTION_RIGHT: (0.0, -1.0, 0.0),
    drone_pb2.DroneCommand.DIRECTION_UP: (0.0, 0.0, 1.0),
    drone_pb2.DroneCommand.DIRECTION_DOWN: (0.0, 0.0, -1.0),
}


def command_motion(cmd: drone_pb2.DroneCommand, takeoff_height_m: float) -> tuple[F64, float] | None:
    """Body-frame displacement and yaw change a command asks for (None: no motion)."""
    if cmd.kind == Kind.KIND_TAKEOFF:
        return np.array([0.0, 0.0, takeoff_height_m]), 0.0
    if cmd.kind == Kind.KIND_MOVE and cmd.direction in DIRS:
        return np.asarray(DIRS[cmd.direction]) * cmd.distance_m, 0.0
    if cmd.kind == Kind.KIND_ROTATE:
        return np.zeros(3), cmd.angle_rad
    if cmd.kind == Kind.KIND_GO:
        return geometry.from_vec3(cmd.target_m), 0.0
    return None


def rgbd_arrays(msg: rover_pb2.RgbdFrame) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32], F64]:
    """(rgb, depth in metres, T_world_camera) of an RgbdFrame; ValueError naming what is wrong."""
    rgb = np.asarray(geometry.image_array(msg.color), dtype=np.uint8)
    raw = geometry.image_array(msg.depth)
    if msg.depth.encoding == "16UC1":
        if msg.depth_scale <= 0:
            raise ValueError(f"RgbdFrame depth_scale must be > 0, got {msg.depth_scale}")
        depth = raw.astype(np.float32) / np.float32(msg.depth_scale)
    elif msg.depth.encoding == "32FC1":
        depth = raw.astype(np.float32)
    else:
        raise ValueError(f"RgbdFrame depth encoding {msg.depth.encoding!r} is not 16UC1 or 32FC1")
    if rgb.shape[:2] != depth.shape[:2]:
        raise ValueError(f"RgbdFrame colour {rgb.shape[:2]} and depth {depth.shape[:2]} differ in size")
    if not msg.HasField("odom_T_world_camera"):
        raise ValueError("RgbdFrame has no odom_T_world_camera (the camera pose is needed)")
    return rgb, depth, geometry.pose_to_T(msg.odom_T_world_camera)


class DroneTrack:
    """Bus wiring of one drone's :class:`DroneTracker`."""

    def __init__(self, node: Node, drone_id: str, settings: TrackerSettings) -> None:
        self.node, self.id, self.settings = node, drone_id, settings
        self.tracker: DroneTracker | None = None
        self.latest_image: npt.NDArray[np.uint8] | None = None
        self.intrinsics: common_pb2.CameraIntrinsics | None = None
        self._lock = threading.Lock()
        self._t0_ns: int | None = None
        self._pose_pub = node.publisher(keys.drone_pose(drone_id), tracker_pb2.TrackedPose)

    def t_s(self, stamp_ns: int) -> float:
        if self._t0_ns is None:
            self._t0_ns = stamp_ns
        return (stamp_ns - self._t0_ns) * 1e-9

    def on_video(self, msg: drone_pb2.DroneVideoFrame, _key: str) -> None:
        img = np.asarray(geometry.image_array(msg.image), dtype=np.uint8)
        if img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"drone video frame must be RGB, got shape {img.shape}")
        geometry.check_intrinsics(msg.intrinsics)
        with self._lock:
            self.latest_image, self.intrinsics = img, msg.intrinsics
            tr = self.tracker
            if tr is None:
                return
            est = tr.on_drone_frame(self.t_s(msg.header.stamp_ns), img)
        self.publish(est, msg.header.stamp_ns)

    def on_state(self, msg: drone_pb2.DroneState, _key: str) -> None:
        if self.tracker is not None and not msg.stale:
            self.tracker.set_attitude(msg.roll_rad, msg.pitch_rad)

    def handover(self, rover: RoverView, stamp_ns: int) -> bool:
        from resight.render import PointMap, render

        if self.latest_image is None or self.intrinsics is None or rover.frame is None:
            log.warning("drone %s: take-off without a drone frame or a rover frame; no hand-over", self.id)
            return False
        rgb, depth, T_wc_rover = rover.frame
        pm = PointMap.from_rgbd(rgb, depth, rover.intrinsics, T_wc_rover)
        T_wc_drone = T_wc_rover @ geometry.make_T(np.eye(3), self.settings.seat_in_rover_camera_m)
        view = render(pm, T_wc_drone, self.intrinsics)
        K = geometry.K_of(self.intrinsics)
        tr = DroneTracker(K, self.settings.camera_in_body_m)
        T_wb = T_wc_drone @ tr.T_camera_body
        intr = self.intrinsics
        scaled = geometry.scaled_intrinsics(intr, tr.params.vo.scale)
        tr.depth_provider = lambda T: render(pm, T, scaled, want={"depth"}).depth_m

        def rendered(T: npt.NDArray[np.float64]) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32]]:
            v = render(pm, T, scaled, want={"color", "depth"})
            return v.color, v.depth_m

        tr.render_provider = rendered  # the map-anchored VO
        n3d = tr.handover(self.t_s(stamp_ns), self.latest_image, T_wb, view.depth_m)
        log.info("drone %s: hand-over with %d features on the rover's 3-D points", self.id, n3d)
        self.tracker = tr
        return True

    def on_cmd_sent(self, msg: drone_pb2.DroneCommand, rover: RoverView) -> None:
        with self._lock:
            if msg.kind == Kind.KIND_TAKEOFF:
                self.handover(rover, msg.header.stamp_ns or time.time_ns())
            motion = command_motion(msg, self.settings.takeoff_height_m)
            if self.tracker is not None and motion is not None:
                self.tracker.command(self.t_s(msg.header.stamp_ns or time.time_ns()), motion[0], motion[1])

    def on_detection(self, det_world: F64, depth_m: float, stamp_ns: int) -> None:
        with self._lock:
            if self.tracker is None:
                return
            est = self.tracker.on_rover_detection(self.t_s(stamp_ns), det_world, depth_m)
        self.publish(est, stamp_ns)

    def publish(self, est: Estimate, stamp_ns: int) -> None:
        T = est.T_world_body
        msg = tracker_pb2.TrackedPose(
            header=common_pb2.Header(stamp_ns=stamp_ns, frame_id="world"),
            drone_id=self.id,
            position_m=geometry.vec3(est.position_m),
            yaw_rad=est.yaw_rad,
            T_world_body=geometry.T_to_pose(T),
            covariance=[float(v) for v in est.covariance.ravel()],
            yaw_var_rad2=est.yaw_var,
            vo_used=est.vo_used,
            rover_used=est.rover_used,
            vo_features=est.vo.n_inliers if est.vo is not None else 0,
            lost=est.lost,
        )
        if est.vo is not None and est.vo.T_world_camera is not None:
            tr = self.tracker
            assert tr is not None
            msg.vo_position_m.CopyFrom(geometry.vec3((est.vo.T_world_camera @ tr.T_camera_body)[:3, 3]))
        self._pose_pub.put(msg)


class RoverView:
    """The rover's latest frame and the drone detector on its stream."""

    def __init__(self, node: Node, rover_id: str) -> None:
        self.rover_id = rover_id
        self.frame: tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32], F64] | None = None
        self.intrinsics = common_pb2.CameraIntrinsics()
        self.detector: DroneDetector | None = None
        self._pub = node.publisher(keys.rover_detection(rover_id), tracker_pb2.DroneDetection)

    def on_rgbd(self, msg: rover_pb2.RgbdFrame) -> tuple[F64, float] | None:
        rgb, depth, T = rgbd_arrays(msg)
        geometry.check_intrinsics(msg.intrinsics)
        self.frame, self.intrinsics = (rgb, depth, T), msg.intrinsics
        if self.detector is None:
            self.detector = DroneDetector(geometry.K_of(msg.intrinsics))
        det = self.detector.detect(rgb, depth, T)
        out = tracker_pb2.DroneDetection(
            header=common_pb2.Header(stamp_ns=msg.header.stamp_ns, frame_id="world"),
            rover_id=self.rover_id,
            detected=det is not None,
        )
        if det is None:
            self._pub.put(out)
            return None
        out.u_min, out.v_min, out.u_max, out.v_max = det.box
        out.depth_m, out.score = det.depth_m, det.score
        out.position_world_m.CopyFrom(geometry.vec3(det.position_world_m))
        out.position_camera_m.CopyFrom(geometry.vec3(det.position_camera_m))
        self._pub.put(out)
        return det.position_world_m, det.depth_m


class TrackerService:
    def __init__(self, node: Node, settings: TrackerSettings) -> None:
        self.node, self.settings = node, settings
        self.rover = RoverView(node, settings.rover_id)
        self.drones = {d: DroneTrack(node, d, settings) for d in settings.drone_ids}

    def start(self) -> None:
        for d, track in self.drones.items():
            self.node.subscribe(keys.drone_video(d), drone_pb2.DroneVideoFrame, track.on_video)
            self.node.subscribe(keys.drone_state(d), drone_pb2.DroneState, track.on_state)
            self.node.subscribe(keys.drone_cmd_sent(d), drone_pb2.DroneCommand, self._cmd_handler(track))
        self.node.subscribe(keys.rover_rgbd(self.settings.rover_id), rover_pb2.RgbdFrame, self._on_rgbd)

    def _cmd_handler(self, track: DroneTrack) -> Callable[[drone_pb2.DroneCommand, str], None]:
        def handler(msg: drone_pb2.DroneCommand, _key: str) -> None:
            track.on_cmd_sent(msg, self.rover)

        return handler

    def _on_rgbd(self, msg: rover_pb2.RgbdFrame, _key: str) -> None:
        det = self.rover.on_rgbd(msg)
        if det is None:
            return
        # one rover sees one drone at a time here: give it to the nearest track
        best, best_d = None, math.inf
        for track in self.drones.values():
            if track.tracker is None or track.tracker.filter is None:
                continue
            dist = float(np.linalg.norm(track.tracker.filter.position - det[0]))
            if dist < best_d:
                best, best_d = track, dist
        if best is not None:
            best.on_detection(det[0], det[1], msg.header.stamp_ns)

    def close(self) -> None:
        return None
