"""rover_sensing on the bus.

Inputs: an ``RgbdSource`` (simulator ``keys.sim_camera``, a TUM folder, or a RealSense); the rover
base over serial (``RoverBasePort``); queryable ``keys.rover_cmd(id)`` (RoverCommand → RoverCommandAck);
queryable ``keys.rover_reset(id)`` (RoverReset → RoverResetAck: the rover was put back at a known pose).
Outputs: ``RgbdFrame`` on ``keys.rover_rgbd(id)`` (with ``odom_T_world_camera`` = the current
estimate and ``is_keyframe``), ``WheelOdometry`` on ``keys.rover_odom(id)``, ``RoverPose`` on
``keys.rover_pose(id)``; keyframes as ``MapKeyframe`` queries to ``keys.MAP_KEYFRAME``; accepted
relocalizations spread over the keyframes fused since the previous one as ``PoseCorrection`` on
``keys.MAP_CORRECTION``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

import numpy as np
import serial
from resight import geometry
from resight.bus import keys
from resight.bus.node import Node, RequestError
from resight.geometry import T_to_pose, image_msg, make_T, pose_to_T, rot_z, yaw_of
from resight.paths import rover_serial_link
from resight.render import PointMap, View
from resight.render.client import render_remote_or_local
from resight.v1 import common_pb2, map_pb2, rover_pb2

from resight_rover_sensing.base import RoverBasePort, UgvSerialBase
from resight_rover_sensing.localize import KeyframeDecision, RoverLocalizer, keyframe_due, planar
from resight_rover_sensing.odometry import WheelOdometer, twist_to_wheels
from resight_rover_sensing.relocalize import F64
from resight_rover_sensing.settings import RoverSensingSettings
from resight_rover_sensing.sources import RealSenseSource, RgbdSample, RgbdSource, SimCameraSource, TumFolder

log = logging.getLogger(__name__)


class RoverSensingService:
    def __init__(
        self,
        node: Node,
        settings: RoverSensingSettings,
        *,
        source: RgbdSource | None = None,
        base: RoverBasePort | None = None,
    ) -> None:
        self.node = node
        self.s = settings
        self.rid = settings.rover_id
        self.vehicle = f"rover/{self.rid}"
        self._source = source
        self._base = base
        self._odometer = WheelOdometer(settings.track_m)
        T_base_camera = geometry.camera_from_body(np.eye(4), settings.camera_in_base_m)
        # a base on wheels stays on the floor (corrections keep x, y, yaw); a recorded sequence need not
        planar = settings.planar_base if settings.planar_base is not None else settings.base == "serial"
        self.localizer = RoverLocalizer(T_base_camera, planar_base=planar)
        self.map = PointMap(voxel_m=settings.voxel_m) if settings.local_map else None
        self._lock = threading.Lock()  # the estimate, the odometer, the keyframe state
        # held over one frame's whole processing (up to its keyframe's ack) and by a reset, so a reset
        # falls between two frames: no keyframe of the old state reaches the map store after it
        self._frame_lock = threading.Lock()
        self.resets = 0
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._seq = 0
        self._kf_seq = 0
        self._T_last_kf: F64 | None = None
        self._since_correction: list[tuple[str, F64]] = []  # (keyframe id, T_world_camera) fused
        self._last_decision: KeyframeDecision | None = None
        self._drive_until = 0.0
        self._drive_wheels = (0.0, 0.0)
        self.keyframes_sent = 0
        self._renderer_down_until = 0.0

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> None:
        if self._source is None:
            self._source = self._make_source()
        if self._base is None and self.s.base == "serial":
            port = self.s.serial_port or str(rover_serial_link(self.rid))
            self._base = self._open_base(port)
        self._rgbd_pub = self.node.publisher(keys.rover_rgbd(self.rid), rover_pb2.RgbdFrame)
        self._odom_pub = self.node.publisher(keys.rover_odom(self.rid), rover_pb2.WheelOdometry)
        self._pose_pub = self.node.publisher(keys.rover_pose(self.rid), rover_pb2.RoverPose)
        self._corr_pub = self.node.publisher(keys.MAP_CORRECTION, map_pb2.PoseCorrection, sensor=False)
        self.node.queryable(keys.rover_cmd(self.rid), rover_pb2.RoverCommand, self._on_command)
        self.node.queryable(keys.rover_reset(self.rid), rover_pb2.RoverReset, self._on_reset, capacity=8)
        loops = [("frames", self._frame_loop)]
        if self._base is not None:
            loops += [("odometry", self._odom_loop), ("drive", self._drive_loop)]
        for name, fn in loops:
            t = threading.Thread(target=fn, name=f"rover_sensing:{name}", daemon=True)
            t.start()
            self._threads.append(t)

    def _open_base(self, port: str, timeout_s: float = 30.0) -> UgvSerialBase:
        """Open the base's serial port, waiting for it to appear (the simulator may start later)."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                return UgvSerialBase(port, self.s.baudrate, max_wheel_mps=self.s.max_linear_mps)
            except (serial.SerialException, OSError) as exc:
                if time.monotonic() > deadline:
                    raise RuntimeError(
                        f"rover base serial port {port} did not open within {timeout_s:.0f} s: {exc}"
                    ) from None
                time.sleep(0.5)

    def _make_source(self) -> RgbdSource:
        if self.s.source == "sim":
            return SimCameraSource(self.node, self.rid)
        if self.s.source == "tum":
            assert self.s.tum_dir is not None  # checked by the settings
            return TumFolder(self.s.tum_dir)
        return RealSenseSource()

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=5.0)
        if self._source is not None:
            self._source.close()
        if self._base is not None:
            self._base.close()

    # -- the base -------------------------------------------------------------------------------
    def _on_command(self, cmd: rover_pb2.RoverCommand, _key: str) -> rover_pb2.RoverCommandAck:
        ack = rover_pb2.RoverCommandAck(
            header=common_pb2.Header(stamp_ns=time.time_ns()), rover_id=self.rid, request_id=cmd.request_id
        )
        vals = (cmd.linear_mps, cmd.angular_radps, cmd.duration_s)
        if not all(math.isfinite(v) for v in vals):
            ack.error = "linear_mps, angular_radps and duration_s must be finite"
        elif abs(cmd.linear_mps) > self.s.max_linear_mps:
            ack.error = f"|linear_mps| {abs(cmd.linear_mps):.3f} exceeds {self.s.max_linear_mps} m/s"
        elif abs(cmd.angular_radps) > self.s.max_angular_radps:
            ack.error = f"|angular_radps| {abs(cmd.angular_radps):.3f} exceeds {self.s.max_angular_radps} rad/s"
        elif cmd.duration_s < 0 or cmd.duration_s > 60:
            ack.error = f"duration_s {cmd.duration_s} outside 0..60 s"
        elif self._base is None:
            ack.error = "this rover_sensing has no base (RESIGHT_ROVER_SENSING_BASE=none)"
        if ack.error:
            return ack
        wheels = twist_to_wheels(cmd.linear_mps, cmd.angular_radps, self.s.track_m)
        assert self._base is not None
        with self._lock:
            self._drive_wheels = wheels
            self._drive_until = time.monotonic() + cmd.duration_s if cmd.duration_s > 0 else 0.0
        self._base.set_wheel_speeds(*wheels)
        ack.accepted = True
        return ack

    def _on_reset(self, req: rover_pb2.RoverReset, _key: str) -> rover_pb2.RoverResetAck:
        ack = rover_pb2.RoverResetAck(header=common_pb2.Header(stamp_ns=time.time_ns()), request_id=req.request_id)
        if req.rover_id and req.rover_id != self.rid:
            ack.error = f"unknown rover {req.rover_id!r}: this rover_sensing is rover {self.rid!r}"
            return ack
        try:
            T = pose_to_T(req.T_world_base) if req.HasField("T_world_base") else np.eye(4)
        except ValueError as exc:
            ack.error = f"T_world_base: {exc}"
            return ack
        self.reset(T)
        ack.accepted = True
        return ack

    def reset(self, T_world_base: F64) -> None:
        """The rover was put back at ``T_world_base`` (an operator's initial pose): the estimate and
        the wheel odometer restart there, the next base feedback is the odometers' new baseline (a
        simulator reset restarts them from 0: that jump is not motion), the next camera frame is a
        keyframe, the local map is emptied, pending corrections and any timed drive are dropped."""
        if self.localizer.planar_base:
            T_world_base = planar(T_world_base)
        with self._frame_lock, self._lock:
            self._odometer = WheelOdometer(
                self.s.track_m, float(T_world_base[0, 3]), float(T_world_base[1, 3]), yaw_of(T_world_base)
            )
            self.localizer.reset(T_world_base)
            self._T_last_kf = None
            self._since_correction = []
            self._last_decision = None
            if self.map is not None:
                self.map = PointMap(voxel_m=self.s.voxel_m, version=self.map.version + 1)
            self._drive_until, self._drive_wheels = 0.0, (0.0, 0.0)
            self.resets += 1
            T_est = self.localizer.T_world_base.copy()
        if self._base is not None:
            self._base.stop()
        log.info(
            "rover reset to (%.3f, %.3f) m, yaw %.1f°",
            T_est[0, 3],
            T_est[1, 3],
            math.degrees(yaw_of(T_est)),
        )
        self._publish_pose(common_pb2.Header(stamp_ns=time.time_ns(), frame_id="world"), T_est, None)

    def health_counters(self) -> dict[str, float]:
        return {"rover_sensing.resets": float(self.resets), "rover_sensing.keyframes_sent": float(self.keyframes_sent)}

    def _drive_loop(self) -> None:
        """Renew a command with a duration every 0.2 s (the base stops after 1 s without one)."""
        assert self._base is not None
        while not self._stop.wait(0.2):
            with self._lock:
                until, wheels = self._drive_until, self._drive_wheels
            if until == 0.0:
                continue
            if time.monotonic() >= until:
                with self._lock:
                    self._drive_until = 0.0
                self._base.stop()
            else:
                self._base.set_wheel_speeds(*wheels)

    def _odom_loop(self) -> None:
        assert self._base is not None
        last = 0
        while not self._stop.is_set():
            fb = self._base.wait_feedback(last, 0.5)
            if fb is None:
                continue
            last = fb.stamp_ns
            with self._lock:  # with the estimate: a reset replaces the odometer between two updates
                T_odom = self._odometer.update(fb.left_distance_m, fb.right_distance_m)
                T_est = self.localizer.on_odometry(T_odom)
                dec = self._last_decision
            hdr = common_pb2.Header(stamp_ns=fb.stamp_ns, frame_id="world")
            self._odom_pub.put(
                rover_pb2.WheelOdometry(
                    header=hdr,
                    rover_id=self.rid,
                    left_speed_mps=fb.left_mps,
                    right_speed_mps=fb.right_mps,
                    left_distance_m=fb.left_distance_m,
                    right_distance_m=fb.right_distance_m,
                    T_world_base=T_to_pose(T_odom),
                    roll_rad=fb.roll_rad,
                    pitch_rad=fb.pitch_rad,
                    yaw_rad=fb.yaw_rad,
                    battery_v=fb.battery_v,
                )
            )
            self._publish_pose(hdr, T_est, dec)

    def _publish_pose(self, hdr: common_pb2.Header, T_est: F64, dec: KeyframeDecision | None) -> None:
        msg = rover_pb2.RoverPose(
            header=hdr,
            rover_id=self.rid,
            T_world_base=T_to_pose(T_est),
            T_world_camera=T_to_pose(T_est @ self.localizer.T_base_camera),
            source=rover_pb2.RoverPose.SOURCE_RELOCALIZED
            if self.localizer.corrections
            else rover_pb2.RoverPose.SOURCE_ODOMETRY,
        )
        if dec is not None and dec.reloc is not None and dec.reloc.accepted:
            msg.inliers = dec.reloc.inliers
            msg.correction_m = dec.correction_m
            msg.correction_rad = dec.correction_rad
        self._pose_pub.put(msg)

    # -- frames ---------------------------------------------------------------------------------
    def _frame_loop(self) -> None:
        assert self._source is not None
        period = 1.0 / self.s.tum_rate_hz if isinstance(self._source, TumFolder) else 0.0
        while not self._stop.is_set():
            if self._source.exhausted:
                self._stop.wait(0.5)
                continue
            try:
                sample = self._source.read(0.5)
            except ValueError as exc:  # a corrupt file of a folder source: skip it, keep going
                log.warning("RGB-D frame skipped: %s", exc)
                continue
            if sample is None:
                continue
            try:
                with self._frame_lock:
                    self._on_frame(sample)
            except RequestError as exc:
                log.warning("keyframe not stored (map store unavailable?): %s", exc)
            if period:
                self._stop.wait(period)

    def _on_frame(self, sample: RgbdSample) -> None:
        if self._base is None and sample.T_world_camera_truth is not None:
            # a recorded sequence without a base: its poses stand in for odometry
            T_base = sample.T_world_camera_truth @ geometry.inv_T(self.localizer.T_base_camera)
            with self._lock:
                if self._seq == 0:
                    self.localizer.reset(T_base)
                self.localizer.on_odometry(T_base)
        with self._lock:
            T_est = self.localizer.T_world_base.copy()
        is_kf = keyframe_due(
            self._T_last_kf, T_est, self.s.keyframe_distance_m, math.radians(self.s.keyframe_angle_deg)
        )
        self._seq += 1
        stamp_ns = int(sample.stamp_s * 1e9) if sample.stamp_s > 0 else time.time_ns()
        intr = sample.intrinsics
        frame = rover_pb2.RgbdFrame(
            header=common_pb2.Header(stamp_ns=stamp_ns, frame_id=f"rover/{self.rid}/camera"),
            rover_id=self.rid,
            seq=self._seq,
            intrinsics=intr,
            color=image_msg(sample.rgb, "rgb8"),
            depth=image_msg(sample.depth_raw, "16UC1"),
            depth_scale=sample.depth_scale,
            odom_T_world_camera=T_to_pose(T_est @ self.localizer.T_base_camera),
            is_keyframe=is_kf,
        )
        self._rgbd_pub.put(frame)
        if not is_kf:
            return
        self._T_last_kf = T_est
        self._keyframe(sample, stamp_ns)

    def _render_fn(self, intr: common_pb2.CameraIntrinsics) -> Callable[[F64], View]:
        def fn(T: F64) -> View:
            # after a renderer service did not answer, render locally for 10 s before asking again
            node = self.node if time.monotonic() >= self._renderer_down_until else None
            v = render_remote_or_local(node, self.map, [T], intr, timeout_s=self.s.render_timeout_s)[0]
            if node is not None and v.source == "local":
                self._renderer_down_until = time.monotonic() + 10.0
            return v

        return fn

    def _keyframe(self, sample: RgbdSample, stamp_ns: int) -> None:
        intr = sample.intrinsics
        have_map = self.map is not None and len(self.map) > 0
        render_fn = self._render_fn(intr) if (self.s.relocalize and have_map) else None
        with self._lock:
            dec = self.localizer.on_keyframe(render_fn, sample.rgb, intr, sample.depth_m)
            self._last_decision = dec
        if dec.reloc is not None and dec.reloc.accepted:
            self._spread_correction(dec)
            self._publish_pose(common_pb2.Header(stamp_ns=stamp_ns, frame_id="world"), dec.T_world_base, dec)
        elif dec.reloc is not None:
            log.debug("relocalization refused: %s", dec.reloc.reason)
        if not dec.fuse:
            return
        self._kf_seq += 1
        kid = f"{self.vehicle.replace('/', '-')}-{stamp_ns}-{self._kf_seq}"
        kf = map_pb2.MapKeyframe(
            header=common_pb2.Header(stamp_ns=stamp_ns, frame_id="world"),
            keyframe_id=kid,
            vehicle_id=self.vehicle,
            source=map_pb2.MapKeyframe.SOURCE_ROVER,
            T_world_camera=T_to_pose(dec.T_world_camera),
            intrinsics=intr,
            color=image_msg(sample.rgb, "rgb8"),
            depth=image_msg(sample.depth_raw, "16UC1"),
            depth_scale=sample.depth_scale,
        )
        if self.map is not None:
            self.map.integrate(sample.rgb, sample.depth_m, intr, dec.T_world_camera, max_depth_m=6.0)
        ack = self.node.request(keys.MAP_KEYFRAME, kf, map_pb2.KeyframeAck, timeout_s=self.s.store_timeout_s)
        if not ack.stored:
            log.warning("map store refused keyframe %s: %s", kid, ack.error)
            return
        self.keyframes_sent += 1
        self._since_correction.append((kid, dec.T_world_camera))

    def _spread_correction(self, dec: KeyframeDecision) -> None:
        """Share an accepted jump among the keyframes fused since the last one (linearly in x, y, yaw)."""
        pending, self._since_correction = self._since_correction, []
        if not pending or dec.correction_m < 1e-4 and dec.correction_rad < 1e-4:
            return
        # the jump in the world frame: T_new = D · T_old for the current camera
        assert dec.reloc is not None
        D = dec.T_world_camera @ geometry.inv_T(dec.reloc.T_claimed)
        dx, dy, dyaw = D[0, 3], D[1, 3], yaw_of(D)
        ids, poses = [], []
        n = len(pending)
        for k, (kid, T) in enumerate(pending, start=1):
            a = k / (n + 1)
            Dk = make_T(rot_z(a * dyaw), (a * dx, a * dy, 0.0))
            ids.append(kid)
            poses.append(T_to_pose(Dk @ T))
        self._corr_pub.put(
            map_pb2.PoseCorrection(
                header=common_pb2.Header(stamp_ns=time.time_ns(), frame_id="world"),
                vehicle_id=self.vehicle,
                keyframe_ids=ids,
                T_world_camera=poses,
            )
        )
