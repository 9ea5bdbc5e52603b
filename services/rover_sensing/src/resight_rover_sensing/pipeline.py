"""rover_sensing's one composition: base feedback and RGB-D frames in, messages out, no bus (the live
service and the lock-step evaluation both drive this object).

- :meth:`RoverSensingPipeline.on_feedback`: the base's odometers → wheel odometry → the estimate
  (:class:`RoverLocalizer`) → ``WheelOdometry`` and ``RoverPose``;
- :meth:`RoverSensingPipeline.on_frame`: an RGB-D sample → ``RgbdFrame`` stamped with the estimate;
  when a keyframe is due (travelled distance / turned angle), render-and-compare relocalization
  against the map (paper Fig. 5, through the caller's ``render_fn``: the renderer service, or the
  local map), an accepted correction spread over the keyframes fused since the last one
  (``PoseCorrection``), and the keyframe to store (``MapKeyframe``);
  (:meth:`~RoverSensingPipeline.keyframe` in steps — job, relocalize, done, integrate — so a live
  service can relocalize off the thread that carries odometry and frames);
- :meth:`RoverSensingPipeline.keyframe_stored`: the map store acknowledged it;
- :meth:`RoverSensingPipeline.reset`: the rover was put back at a known pose.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from resight import geometry, vehicles
from resight.geometry import T_to_pose, make_T, rot_z, yaw_of
from resight.relocalize import F64, RelocResult
from resight.render import PointMap, View
from resight.v1 import common_pb2, map_pb2, rover_pb2

from resight_rover_sensing.base import BaseFeedback
from resight_rover_sensing.localize import KeyframeDecision, RoverLocalizer, keyframe_due, planar
from resight_rover_sensing.odometry import WheelOdometer
from resight_rover_sensing.tum import RgbdSample

RenderFn = Callable[[F64], View]


@dataclass(frozen=True)
class RoverSetup:
    rover_id: str = "0"
    track_m: float = vehicles.ROVER_TRACK_M
    camera_in_base_m: tuple[float, float, float] = vehicles.ROVER_CAMERA_IN_BASE_M
    planar_base: bool = True  # a base on wheels stays on the floor (corrections keep x, y, yaw)
    keyframe_distance_m: float = 0.3
    keyframe_angle_rad: float = math.radians(12.0)
    relocalize: bool = True
    local_map: bool = True  # keep a map here for rendering without a renderer
    voxel_m: float = 0.01
    # no base (a recorded sequence): the source's poses stand in for odometry
    poses_from_source: bool = False


@dataclass
class FrameOut:
    frame: rover_pb2.RgbdFrame
    keyframe: map_pb2.MapKeyframe | None = None  # to store (then :meth:`keyframe_stored`)
    correction: map_pb2.PoseCorrection | None = None  # to the map store
    pose: rover_pb2.RoverPose | None = None  # the estimate after an accepted relocalization
    decision: KeyframeDecision | None = None
    fused: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class KeyframeJob:
    """A keyframe on its way through relocalization (:meth:`RoverSensingPipeline.keyframe_job`)."""

    sample: RgbdSample
    stamp_ns: int
    out: FrameOut
    T_claim_base: F64  # the estimate when the frame was taken
    epoch: int  # the pipeline's reset count then
    relocalize: bool  # a map to relocalize against


class RoverSensingPipeline:
    def __init__(self, setup: RoverSetup | None = None) -> None:
        self.setup = s = setup or RoverSetup()
        self.vehicle = f"rover/{s.rover_id}"
        self.odometer = WheelOdometer(s.track_m)
        self.localizer = RoverLocalizer(vehicles.T_base_camera(s.camera_in_base_m), planar_base=s.planar_base)
        self.map = PointMap(voxel_m=s.voxel_m) if s.local_map else None
        self.last_decision: KeyframeDecision | None = None
        self._T_last_kf: F64 | None = None
        self._since_correction: list[tuple[str, F64]] = []  # (keyframe id, T_world_camera) fused
        self._seq = 0
        self._kf_seq = 0
        self.keyframes_stored = 0
        self.epoch = 0  # resets so far: a keyframe begun before one is dropped

    # -- the base -----------------------------------------------------------------------------
    def on_feedback(self, fb: BaseFeedback) -> tuple[rover_pb2.WheelOdometry, rover_pb2.RoverPose]:
        T_odom = self.odometer.update(fb.left_distance_m, fb.right_distance_m)
        T_est = self.localizer.on_odometry(T_odom)
        hdr = common_pb2.Header(stamp_ns=fb.stamp_ns, frame_id="world")
        odom = rover_pb2.WheelOdometry(
            header=hdr,
            rover_id=self.setup.rover_id,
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
        return odom, self.pose_msg(fb.stamp_ns, T_est, self.last_decision)

    def pose_msg(self, stamp_ns: int, T_est: F64, dec: KeyframeDecision | None) -> rover_pb2.RoverPose:
        msg = rover_pb2.RoverPose(
            header=common_pb2.Header(stamp_ns=stamp_ns, frame_id="world"),
            rover_id=self.setup.rover_id,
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
        return msg

    def reset(self, T_world_base: F64, stamp_ns: int) -> rover_pb2.RoverPose:
        """The rover was put back at ``T_world_base``: the estimate and the wheel odometer restart
        there (the next feedback is the odometers' baseline), the next frame is a keyframe, the local
        map is emptied and pending corrections dropped."""
        if self.localizer.planar_base:
            T_world_base = planar(T_world_base)
        self.odometer = WheelOdometer(
            self.setup.track_m, float(T_world_base[0, 3]), float(T_world_base[1, 3]), yaw_of(T_world_base)
        )
        self.localizer.reset(T_world_base)
        self._T_last_kf = None
        self._since_correction = []
        self.last_decision = None
        self.epoch += 1
        if self.map is not None:
            self.map = PointMap(voxel_m=self.setup.voxel_m, version=self.map.version + 1)
        return self.pose_msg(stamp_ns, self.localizer.T_world_base.copy(), None)

    # -- frames ---------------------------------------------------------------------------------
    def on_frame(self, sample: RgbdSample, stamp_ns: int, render_fn: RenderFn | None = None) -> FrameOut:
        """:meth:`frame` and, when it is a keyframe, :meth:`keyframe`, in one call."""
        out = self.frame(sample, stamp_ns)
        if out.frame.is_keyframe:
            self.keyframe(sample, stamp_ns, render_fn, out)
        return out

    def frame(self, sample: RgbdSample, stamp_ns: int) -> FrameOut:
        """The frame as published, stamped with the estimate; ``frame.is_keyframe`` says whether
        :meth:`keyframe` is due for it (publish the frame first: the keyframe takes longer)."""
        if self.setup.poses_from_source and sample.T_world_camera_truth is not None:
            # a recorded sequence without a base: its poses stand in for odometry
            T_base = sample.T_world_camera_truth @ geometry.inv_T(self.localizer.T_base_camera)
            if self._seq == 0:
                self.localizer.reset(T_base)
            self.localizer.on_odometry(T_base)
        T_est = self.localizer.T_world_base.copy()
        s = self.setup
        is_kf = keyframe_due(self._T_last_kf, T_est, s.keyframe_distance_m, s.keyframe_angle_rad)
        self._seq += 1
        frame = rover_pb2.RgbdFrame(
            header=common_pb2.Header(stamp_ns=stamp_ns, frame_id=f"rover/{s.rover_id}/camera"),
            rover_id=s.rover_id,
            seq=self._seq,
            intrinsics=sample.intrinsics,
            color=sample.color_msg(),
            depth=sample.depth_msg(),
            depth_scale=sample.depth_scale,
            odom_T_world_camera=T_to_pose(T_est @ self.localizer.T_base_camera),
            is_keyframe=is_kf,
        )
        if is_kf:
            self._T_last_kf = T_est
        return FrameOut(frame)

    def keyframe(self, sample: RgbdSample, stamp_ns: int, render_fn: RenderFn | None, out: FrameOut) -> FrameOut:
        """Relocalization against the map through ``render_fn`` (the map at a camera pose with the
        frame's intrinsics; None: none), a correction to spread, the keyframe to store: in one call
        :meth:`keyframe_job` → :meth:`relocalize` → :meth:`keyframe_done` → :meth:`integrate` (a live
        service runs the middle and the last off the thread that carries odometry and frames)."""
        job = self.keyframe_job(sample, stamp_ns, out)
        self.keyframe_done(job, self.relocalize(job, render_fn))
        self.integrate(job)
        return out

    def keyframe_job(self, sample: RgbdSample, stamp_ns: int, out: FrameOut) -> KeyframeJob:
        """What a keyframe's processing needs, taken with the frame: the estimate it claims, the reset epoch."""
        have_map = self.map is not None and len(self.map) > 0
        T_claim = self.localizer.T_world_base.copy()
        return KeyframeJob(sample, stamp_ns, out, T_claim, self.epoch, self.setup.relocalize and have_map)

    def relocalize(self, job: KeyframeJob, render_fn: RenderFn | None) -> RelocResult | None:
        """The slow part (renders, SIFT, PnP): touches no estimate, so it may run beside :meth:`on_feedback`
        and :meth:`frame`; None when there is no map (or no ``render_fn``) to relocalize against."""
        if not job.relocalize or render_fn is None:
            return None
        s = job.sample
        return self.localizer.relocalize(render_fn, s.rgb, s.intrinsics, job.T_claim_base, s.depth_m)

    def keyframe_done(self, job: KeyframeJob, reloc: RelocResult | None, now_ns: int | None = None) -> FrameOut:
        """Apply a keyframe's relocalization to the estimate as it is now (the odometry since the keyframe
        kept) and build what goes out: the correction, the pose (stamped ``now_ns``, default the frame's),
        the keyframe to store. A job from before a :meth:`reset` is dropped (nothing goes out)."""
        out = job.out
        if job.epoch != self.epoch:
            return out
        dec = self.localizer.apply_keyframe(job.T_claim_base, reloc)
        self.last_decision = out.decision = dec
        if dec.reloc is not None and dec.reloc.accepted:
            out.correction = self._spread_correction(dec)
            stamp = job.stamp_ns if now_ns is None else now_ns
            out.pose = self.pose_msg(stamp, self.localizer.T_world_base.copy(), dec)
        if not dec.fuse:
            return out
        self._kf_seq += 1
        sample, stamp_ns = job.sample, job.stamp_ns
        kid = f"{self.vehicle.replace('/', '-')}-{stamp_ns}-{self._kf_seq}"
        out.keyframe = map_pb2.MapKeyframe(
            header=common_pb2.Header(stamp_ns=stamp_ns, frame_id="world"),
            keyframe_id=kid,
            vehicle_id=self.vehicle,
            source=map_pb2.MapKeyframe.SOURCE_ROVER,
            T_world_camera=T_to_pose(dec.T_world_camera),
            intrinsics=sample.intrinsics,
            color=sample.color_msg(),
            depth=sample.depth_msg(),
            depth_scale=sample.depth_scale,
        )
        return out

    def integrate(self, job: KeyframeJob) -> None:
        """Fuse a keyframe :meth:`keyframe_done` decided to keep into the local map (slow; the map is read
        only by :meth:`relocalize`'s renders: call both from one thread)."""
        dec = job.out.decision
        if self.map is None or job.epoch != self.epoch or job.out.keyframe is None or dec is None:
            return
        s = job.sample
        self.map.integrate(s.rgb, s.depth_m, s.intrinsics, dec.T_world_camera, max_depth_m=6.0)

    def keyframe_stored(self, kf: map_pb2.MapKeyframe) -> None:
        """The map store acknowledged ``kf``: a later correction moves it too."""
        self.keyframes_stored += 1
        self._since_correction.append((kf.keyframe_id, geometry.pose_to_T(kf.T_world_camera)))

    def _spread_correction(self, dec: KeyframeDecision) -> map_pb2.PoseCorrection | None:
        """Share an accepted jump among the keyframes fused since the last one (linearly in x, y, yaw)."""
        pending, self._since_correction = self._since_correction, []
        if not pending or dec.correction_m < 1e-4 and dec.correction_rad < 1e-4:
            return None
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
        return map_pb2.PoseCorrection(
            header=common_pb2.Header(frame_id="world"),
            vehicle_id=self.vehicle,
            keyframe_ids=ids,
            T_world_camera=poses,
        )
