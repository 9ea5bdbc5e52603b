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
from resight.bus.channels import Closed, RingChannel
from resight.bus.node import Node, RequestError
from resight.geometry import pose_to_T, yaw_of
from resight.paths import rover_serial_link
from resight.relocalize import F64
from resight.render import PointMap, View
from resight.render.client import render_remote_or_local
from resight.v1 import common_pb2, map_pb2, rover_pb2

from resight_rover_sensing.base import RoverBasePort, UgvSerialBase
from resight_rover_sensing.localize import RoverLocalizer
from resight_rover_sensing.odometry import twist_to_wheels
from resight_rover_sensing.pipeline import KeyframeJob, RoverSensingPipeline, RoverSetup
from resight_rover_sensing.preview import PreviewPublisher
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
        keyframe_queue: int = 2,
    ) -> None:
        self.node = node
        self.s = settings
        self.rid = settings.rover_id
        self.vehicle = f"rover/{self.rid}"
        self._source = source
        self._base = base
        # a base on wheels stays on the floor (corrections keep x, y, yaw); a recorded sequence need not
        planar = settings.planar_base if settings.planar_base is not None else settings.base == "serial"
        self.pipeline = RoverSensingPipeline(
            RoverSetup(
                rover_id=settings.rover_id,
                track_m=settings.track_m,
                camera_in_base_m=settings.camera_in_base_m,
                planar_base=planar,
                keyframe_distance_m=settings.keyframe_distance_m,
                keyframe_angle_rad=math.radians(settings.keyframe_angle_deg),
                relocalize=settings.relocalize,
                local_map=settings.local_map,
                voxel_m=settings.voxel_m,
                poses_from_source=base is None and settings.base == "none",
            )
        )
        # the estimate, the odometer, the keyframe state: held only for the cheap steps, never over a
        # relocalization, a render or a map-store round trip (odometry and frames must not wait)
        self._lock = threading.Lock()
        # held over one keyframe's whole processing (up to the store's ack) and by a reset, so a reset
        # falls between two keyframes: no keyframe of the old state reaches the map store after it
        self._keyframe_lock = threading.Lock()
        # keyframes waiting for the keyframe thread; when it is behind, the oldest waiting one is dropped
        self._keyframes: RingChannel[KeyframeJob] = RingChannel(keyframe_queue)
        self.keyframes_dropped = 0
        self._stored = threading.Condition()  # notified after each acknowledged keyframe
        self.resets = 0
        self._stop = threading.Event()
        self._preview: PreviewPublisher | None = None  # the viewers' camera, from start()
        self._threads: list[threading.Thread] = []
        self._drive_until = 0.0
        self._drive_wheels = (0.0, 0.0)
        self._renderer_down_until = 0.0

    @property
    def localizer(self) -> RoverLocalizer:
        return self.pipeline.localizer

    @property
    def map(self) -> PointMap | None:
        return self.pipeline.map

    @property
    def keyframes_sent(self) -> int:
        return self.pipeline.keyframes_stored

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> None:
        if self._source is None:
            self._source = self._make_source()
        if self._base is None and self.s.base == "serial":
            port = self.s.serial_port or str(rover_serial_link(self.rid))
            self._base = self._open_base(port)
        self._rgbd_pub = self.node.publisher(keys.rover_rgbd(self.rid), rover_pb2.RgbdFrame)
        self._preview = PreviewPublisher(
            self.node.publisher(keys.rover_preview(self.rid), rover_pb2.RgbdFrame),
            self.s.preview_hz,
            max_side_px=self.s.preview_max_side_px,
            depth_max_side_px=self.s.preview_depth_max_side_px,
            jpeg_quality=self.s.preview_jpeg_quality,
        )
        self._odom_pub = self.node.publisher(keys.rover_odom(self.rid), rover_pb2.WheelOdometry)
        self._pose_pub = self.node.publisher(keys.rover_pose(self.rid), rover_pb2.RoverPose)
        self._corr_pub = self.node.publisher(keys.MAP_CORRECTION, map_pb2.PoseCorrection, sensor=False)
        self.node.queryable(keys.rover_cmd(self.rid), rover_pb2.RoverCommand, self._on_command)
        self.node.queryable(keys.rover_reset(self.rid), rover_pb2.RoverReset, self._on_reset, capacity=8)
        loops = [("frames", self._frame_loop), ("keyframes", self._keyframe_loop)]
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
        if self._preview is not None:
            self._preview.close()
        self._keyframes.close()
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
        with self._keyframe_lock, self._lock:
            pose = self.pipeline.reset(T_world_base, time.time_ns())
            self._drive_until, self._drive_wheels = 0.0, (0.0, 0.0)
            self.resets += 1
        if self._base is not None:
            self._base.stop()
        T_est = geometry.pose_to_T(pose.T_world_base)
        log.info("rover reset to (%.3f, %.3f) m, yaw %.1f°", T_est[0, 3], T_est[1, 3], math.degrees(yaw_of(T_est)))
        self._pose_pub.put(pose)

    def health_counters(self) -> dict[str, float]:
        return {
            "rover_sensing.resets": float(self.resets),
            "rover_sensing.keyframes_sent": float(self.keyframes_sent),
            # garbage from the hardware side: lines of the base that were no UGV message, frames refused
            "rover_sensing.base_bad_lines": float(getattr(self._base, "bad_lines", 0)),
            "rover_sensing.frames_rejected": float(getattr(self._source, "rejected", 0)),
        }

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
                odom, pose = self.pipeline.on_feedback(fb)
            self._odom_pub.put(odom)
            self._pose_pub.put(pose)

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
            self._on_frame(sample)
            if period:
                self._stop.wait(period)

    def _on_frame(self, sample: RgbdSample) -> None:
        """Stamp and publish the frame; a keyframe goes to the keyframe thread (this one never waits)."""
        stamp_ns = int(sample.stamp_s * 1e9) if sample.stamp_s > 0 else time.time_ns()
        with self._lock:
            out = self.pipeline.frame(sample, stamp_ns)
            job = self.pipeline.keyframe_job(sample, stamp_ns, out) if out.frame.is_keyframe else None
        self._rgbd_pub.put(out.frame)
        if self._preview is not None:
            self._preview.offer(out.frame)  # encoded on its own thread, only while someone watches
        if job is not None:
            dropped = self._keyframes.dropped
            self._keyframes.put(job)
            if self._keyframes.dropped > dropped:
                self.keyframes_dropped += 1
                log.debug("keyframe thread behind: the oldest waiting keyframe dropped")

    def _keyframe_loop(self) -> None:
        while True:
            try:
                job = self._keyframes.get(0.5)
            except Closed:
                return
            if job is None:
                continue
            try:
                with self._keyframe_lock:
                    self._keyframe(job)
            except RequestError as exc:
                log.warning("keyframe not stored (map store unavailable?): %s", exc)

    def _keyframe(self, job: KeyframeJob) -> None:
        """Relocalize (renders), apply the result to the estimate as it is now, fuse, store: the slow
        steps outside ``_lock``."""
        with self._lock:
            if job.epoch != self.pipeline.epoch:
                return  # from before a reset
        reloc = self.pipeline.relocalize(job, self._render_fn(job.sample.intrinsics))
        with self._lock:
            out = self.pipeline.keyframe_done(job, reloc, time.time_ns())
        self.pipeline.integrate(job)
        dec = out.decision
        if out.correction is not None:
            out.correction.header.stamp_ns = time.time_ns()
            self._corr_pub.put(out.correction)
        if out.pose is not None:
            self._pose_pub.put(out.pose)
        elif dec is not None and dec.reloc is not None and not dec.reloc.accepted:
            log.debug("relocalization refused: %s", dec.reloc.reason)
        kf = out.keyframe
        if kf is None:
            return
        ack = self.node.request(keys.MAP_KEYFRAME, kf, map_pb2.KeyframeAck, timeout_s=self.s.store_timeout_s)
        if not ack.stored:
            log.warning("map store refused keyframe %s: %s", kf.keyframe_id, ack.error)
            return
        with self._lock:
            self.pipeline.keyframe_stored(kf)
        with self._stored:
            self._stored.notify_all()

    def wait_keyframes_stored(self, n: int, timeout_s: float) -> bool:
        """Wait until ``n`` keyframes are acknowledged by the map store (tests, tools)."""
        with self._stored:
            return self._stored.wait_for(lambda: self.keyframes_sent >= n, timeout_s)

    def _render_fn(self, intr: common_pb2.CameraIntrinsics) -> Callable[[F64], View]:
        def fn(T: F64) -> View:
            # after a renderer service did not answer, render locally for 10 s before asking again
            node = self.node if time.monotonic() >= self._renderer_down_until else None
            v = render_remote_or_local(node, self.map, [T], intr, timeout_s=self.s.render_timeout_s)[0]
            if node is not None and v.source == "local":
                self._renderer_down_until = time.monotonic() + 10.0
            return v

        return fn
