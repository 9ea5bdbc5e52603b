"""The tracker's one composition: messages in, messages out, no bus (the live service and the lock-step
evaluation both drive this object).

Per drone ``{id}``:
- ``Handover`` (the pre-flight's seat estimate) → a render of the rover's map at the seat camera for
  the first features' 3-D points → the track starts there (:meth:`DroneTracker.handover`);
- ``DroneVideoFrame`` → grey (an H.264 unit through the drone's decoder: its luma, no colour; JPEG
  straight to grey) → VO + filter → ``TrackedPose``; the VO's map anchors are renders asked for the
  pose of one frame and applied at the first frame after the answer (:class:`RenderAsk` out,
  :meth:`TrackerPipeline.on_render` in), the VO carrying the estimate forward in between;
- ``DroneState`` → roll/pitch (the ARS tilt prior);
- ``DroneCommand`` sent by drone_link → the locomotion model; its ``DroneCommandAck`` → the motion ends.
Per rover: ``RgbdFrame`` → the drone detector → ``DroneDetection`` (eq. 5) → the nearest track (two
steps, :meth:`TrackerPipeline.detect` and :meth:`TrackerPipeline.fuse`, so that the live service can
run the detector without holding up the drones' frames).

Bad input (a hand-over for a drone this tracker does not track, a render answer for a request that is
no longer wanted, an acknowledgement of a command the tracker never saw, a malformed image) raises
``ValueError`` naming what was wrong; nothing else changes.
"""

from __future__ import annotations

import itertools
import logging
import math
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt
from resight import camera_model, commands, geometry, vehicles, video
from resight.v1 import common_pb2, drone_pb2, rover_pb2, tracker_pb2

from resight_tracker.core import DroneTracker, Estimate, Motion, TrackerParams
from resight_tracker.detect import Detection, DroneDetector
from resight_tracker.vo import RenderedView

log = logging.getLogger(__name__)

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]
MAX_COMMANDED_M = 10.0  # longer than any command drone_link sends (the Tello SDK's go: 5 m a side)
F32 = npt.NDArray[np.float32]


@dataclass(frozen=True)
class TrackerConfig:
    drone_ids: tuple[str, ...] = ("0",)
    rover_id: str = "0"
    camera_in_body_m: tuple[float, float, float] = vehicles.DRONE_CAMERA_IN_BODY_M
    takeoff_height_m: float = vehicles.DRONE_TAKEOFF_HEIGHT_M
    params: TrackerParams = field(default_factory=TrackerParams)
    seed: int = 0


@dataclass(frozen=True)
class RenderAsk:
    """A view of the rover's map the tracker needs: colour and depth at ``T_world_camera`` with
    ``intrinsics`` (the VO's working resolution). Answer it with :meth:`TrackerPipeline.on_render`."""

    request_id: str
    drone_id: str
    purpose: str  # "handover" | "anchor"
    T_world_camera: F64
    intrinsics: common_pb2.CameraIntrinsics


@dataclass
class Outputs:
    poses: list[tracker_pb2.TrackedPose] = field(default_factory=list)
    detections: list[tracker_pb2.DroneDetection] = field(default_factory=list)
    renders: list[RenderAsk] = field(default_factory=list)

    def extend(self, other: Outputs) -> Outputs:
        self.poses += other.poses
        self.detections += other.detections
        self.renders += other.renders
        return self


def rgbd_arrays(msg: rover_pb2.RgbdFrame) -> tuple[U8, F32, F64]:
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


def gray_frame(image: common_pb2.Image) -> U8:
    """The grey image the VO works on, decoded once: a JPEG straight to its luma (no colour image, no
    conversion), an rgb8 frame converted, a mono8 one as it is. ValueError names what is wrong."""
    if image.encoding == "jpeg":
        g = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_GRAYSCALE)
        if g is None:
            raise ValueError(f"undecodable jpeg drone video frame ({len(image.data)} bytes)")
    elif image.encoding in ("rgb8", "mono8"):
        a = np.asarray(geometry.image_array(image), dtype=np.uint8)
        if image.encoding == "rgb8" and (a.ndim != 3 or a.shape[2] != 3):
            raise ValueError(f"drone video frame must be RGB, got shape {a.shape}")
        g = cv2.cvtColor(a, cv2.COLOR_RGB2GRAY) if a.ndim == 3 else a
    else:
        raise ValueError(f"drone video frame encoding must be jpeg, rgb8 or mono8, got {image.encoding!r}")
    if image.width and image.height and g.shape != (image.height, image.width):
        raise ValueError(f"drone video frame says {image.width}x{image.height} but holds {g.shape[1]}x{g.shape[0]}")
    return np.asarray(g, dtype=np.uint8)


@dataclass(frozen=True)
class TrackCheckpoint:
    """A track as :meth:`DroneTrackPipeline.checkpoint` wrote it, checked (:meth:`parse`)."""

    handover_id: str
    stamp_ns: int  # of the estimate
    position_m: F64
    yaw_rad: float
    covariance: F64  # 3 x 3, position
    yaw_var_rad2: float
    motion: Motion | None  # the commanded motion under way, t0_s in seconds of the stamps' clock
    motion_request: str

    @staticmethod
    def parse(snap: dict[str, object], drone_id: str) -> TrackCheckpoint:
        """ValueError names a checkpoint that does not fit this drone's track."""

        def num(d: dict[str, object], key: str) -> float:
            v = d[key]
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{key} is {v!r}, not a finite number")
            return float(v)

        try:
            if snap.get("version") != 1 or snap.get("drone_id") != drone_id:
                raise ValueError(f"it is for drone {snap.get('drone_id')!r}, version {snap.get('version')!r}")
            pos = np.asarray(snap["position_m"], np.float64).reshape(3)
            cov = np.asarray(snap["covariance"], np.float64).reshape(3, 3)
            if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(cov))):
                raise ValueError("non-finite estimate")
            m = snap.get("motion")
            motion = None
            if isinstance(m, dict):
                motion = Motion(
                    np.asarray(m["displacement_body_m"], np.float64).reshape(3),
                    num(m, "yaw_rad"),
                    num(m, "duration_s"),
                    num(m, "t0_ns") * 1e-9,
                    num(m, "yaw0_rad"),
                )
            return TrackCheckpoint(
                handover_id=str(snap.get("handover_id", "")),
                stamp_ns=int(num(snap, "stamp_ns")),
                position_m=pos,
                yaw_rad=num(snap, "yaw_rad"),
                covariance=cov,
                yaw_var_rad2=num(snap, "yaw_var_rad2"),
                motion=motion,
                motion_request=str(m.get("request_id", "")) if isinstance(m, dict) else "",
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"tracker checkpoint for drone {drone_id} does not fit: {exc}") from None


class DroneTrackPipeline:
    """One drone's track: the hand-over, its :class:`DroneTracker`, the renders it waits for."""

    def __init__(self, drone_id: str, config: TrackerConfig, ids: itertools.count[int]) -> None:
        self.id, self.config = drone_id, config
        self.tracker: DroneTracker | None = None
        self.handover_id = ""
        self.latest_image: U8 | None = None
        self.intrinsics: common_pb2.CameraIntrinsics | None = None
        self._ids = ids
        self._t0_ns: int | None = None
        self._handover: tracker_pb2.Handover | None = None  # waiting for its render
        self._asked: dict[str, str] = {}  # request id → purpose, of renders not answered yet
        self._seen: set[str] = set()  # request ids of commands drone_link sent
        self._motion_request = ""  # the command whose motion the locomotion model follows
        self.anchor_renders = 0
        self.frames_decoded = 0  # drone video frames decoded to grey
        self.frames_seen = 0  # of those, frames this pipeline took (a live tracker behind skips some)
        self.frames_tracked = 0  # of those, frames a track was updated with (after a hand-over)
        self.h264: video.H264Decoder | None = None  # this drone's decoder, for h264 frames
        self.flying = False  # the latest fresh DroneState says so
        self._resume: TrackCheckpoint | None = None  # a checkpoint to go on from (see resume())
        self._latest_stamp_ns = 0  # of the frame in latest_image
        self.resumed = 0  # tracks taken over from a checkpoint
        self._resume_motion: tuple[F64, float, float, str] | None = None
        self._undistorter: camera_model.Undistorter | None = None  # the lens of the frames, when they are distorted

    # -- time ---------------------------------------------------------------------------------
    def t_s(self, stamp_ns: int) -> float:
        if self._t0_ns is None:
            self._t0_ns = stamp_ns
        return (stamp_ns - self._t0_ns) * 1e-9

    def work_intrinsics(self) -> common_pb2.CameraIntrinsics:
        """The drone camera at the VO's working resolution (what the renders are asked at)."""
        assert self.intrinsics is not None
        vo = self.config.params.vo
        width = int(self.intrinsics.width)
        scale = max(vo.scale, min(1.0, vo.min_width_px / max(1, width)))
        return geometry.scaled_intrinsics(self.intrinsics, scale)

    def _ask(self, purpose: str, T_world_camera: F64) -> RenderAsk:
        rid = f"{self.id}-{purpose}-{next(self._ids)}"
        self._asked[rid] = purpose
        return RenderAsk(rid, self.id, purpose, T_world_camera, self.work_intrinsics())

    # -- inputs -------------------------------------------------------------------------------
    def on_handover(self, msg: tracker_pb2.Handover) -> Outputs:
        T = geometry.pose_to_T(msg.T_world_body)
        if not np.all(np.isfinite(T)):
            raise ValueError(f"hand-over {msg.handover_id!r}: T_world_body is not finite")
        cov = np.asarray(msg.covariance, np.float64)
        if (
            cov.size not in (0, 9)
            or not np.all(np.isfinite(cov))
            or not (math.isfinite(msg.yaw_var_rad2) and msg.yaw_var_rad2 >= 0)
        ):
            # a NaN covariance started a track whose every pose was NaN
            raise ValueError(
                f"hand-over {msg.handover_id!r}: covariance must be 9 finite values (got {cov.size}) and "
                f"yaw_var_rad2 finite, >= 0 (got {msg.yaw_var_rad2:g})"
            )
        self._handover = msg
        self._resume, self._resume_motion = None, None  # a hand-over of the mission's replaces a take-over
        # whatever was asked for the previous track is of no use to this one, nor a render of the
        # previous hand-over's seat still on its way (its depth is from another pose): asked anew
        self._asked = {}
        return self._ask_handover_render()

    def _ask_handover_render(self) -> Outputs:
        out = Outputs()
        h = self._handover
        if h is None or self.intrinsics is None or "handover" in self._asked.values():
            return out
        T_wc = geometry.pose_to_T(h.T_world_body) @ vehicles.T_body_camera(self.config.camera_in_body_m)
        out.renders.append(self._ask("handover", T_wc))
        return out

    def decode(self, msg: drone_pb2.DroneVideoFrame) -> U8 | None:
        """The grey image of one frame, or None while an H.264 stream waits for a key frame (its
        first, or the next after a lost unit). H.264 units must come in order, every one: the
        caller decodes each (~1 ms) even when it tracks only the newest. ValueError names a bad frame."""
        geometry.check_intrinsics(msg.intrinsics)
        if msg.image.encoding != "h264":
            img = gray_frame(msg.image)
        else:
            if self.h264 is None:
                self.h264 = video.H264Decoder()
            f = self.h264.decode(msg.image.data, int(msg.seq), msg.keyframe)
            if f is None:
                return None
            img = f.luma()
            w, h = msg.image.width, msg.image.height
            if (w and w != img.shape[1]) or (h and h != img.shape[0]):
                raise ValueError(f"h264 drone video frame says {w}x{h} but decodes to {img.shape[1]}x{img.shape[0]}")
        self.frames_decoded += 1
        return img

    def on_video(self, msg: drone_pb2.DroneVideoFrame, image: U8 | None = None) -> Outputs:
        """One frame into the track. ``image``: its grey image when the caller decoded it already
        (:meth:`decode`); else it is decoded here (and an H.264 frame still waiting gives nothing)."""
        img = self.decode(msg) if image is None else image
        if img is None:
            return Outputs()
        self.frames_seen += 1
        first = self.intrinsics is None
        self.latest_image, self.intrinsics = self._rectified(img, msg.intrinsics)
        self._latest_stamp_ns = int(msg.header.stamp_ns)
        out = self._ask_handover_render() if first else Outputs()
        if self._resume is not None and self.tracker is None and self._handover is None:
            out.extend(self._resume_handover())
        tr = self.tracker
        if tr is None:
            return out
        est = tr.on_drone_frame(self.t_s(msg.header.stamp_ns), img)
        self.frames_tracked += 1
        out.poses.append(self.pose_msg(est, msg.header.stamp_ns))
        T = tr.take_render_request()
        if T is not None:
            out.renders.append(self._ask("anchor", T))
            self.anchor_renders += 1
        return out

    def _rectified(self, img: U8, intr: common_pb2.CameraIntrinsics) -> tuple[U8, common_pb2.CameraIntrinsics]:
        """A distorting lens's frame mapped onto its pinhole (same fx, fy, cx, cy), with the pinhole's
        intrinsics: the renders the VO anchors on, its PnP and the locomotion model's projection are a
        pinhole's. One ``cv2.remap`` of the grey image (maps built once per camera); a pinhole's frame
        passes as it is."""
        if not camera_model.is_distorted(intr):
            return img, intr
        u = self._undistorter
        if u is None or u.source != intr:
            u = self._undistorter = camera_model.Undistorter(intr)
        return u.image(img), u.pinhole

    def on_state(self, msg: drone_pb2.DroneState) -> None:
        if not msg.stale and not all(math.isfinite(a) and abs(a) <= math.pi for a in (msg.roll_rad, msg.pitch_rad)):
            # a NaN or 1e300 tilt prior poisoned every later frame's predicted pose (math domain errors)
            raise ValueError(f"drone state roll {msg.roll_rad:g} / pitch {msg.pitch_rad:g} rad is no attitude")
        was_flying = self.flying
        if not msg.stale:
            self.flying = bool(msg.flying)
        if self.tracker is not None and was_flying and not self.flying:
            self.tracker.landed()
        if self.tracker is not None and not msg.stale:
            self.tracker.set_attitude(msg.roll_rad, msg.pitch_rad)
            self.tracker.set_heading(self.t_s(msg.header.stamp_ns), msg.yaw_rad)
            if self.flying and self.tracker.filter is not None:
                self.tracker.set_range(self.t_s(msg.header.stamp_ns), msg.tof_m)
                self.tracker.set_height(self.t_s(msg.header.stamp_ns), msg.height_m)

    # -- the checkpoint: a track survives its process ----------------------------------------------
    def checkpoint(self) -> dict[str, object] | None:
        """The track as JSON-able data (None before a hand-over): the last estimate with its covariance,
        its hand-over id, and the commanded motion under way (the locomotion model goes on from it)."""
        tr = self.tracker
        if tr is None or tr.filter is None or self._t0_ns is None:
            return None
        f = tr.filter
        snap: dict[str, object] = {
            "version": 1,
            "drone_id": self.id,
            "handover_id": self.handover_id,
            "stamp_ns": self._t0_ns + int(round(tr.t_s * 1e9)),
            "position_m": [float(v) for v in f.position],
            "yaw_rad": float(f.yaw),
            "covariance": [float(v) for v in f.position_cov.ravel()],
            "yaw_var_rad2": float(f.yaw_var),
            "motion": None,
        }
        m = tr.motion
        if m is not None:
            snap["motion"] = {
                "request_id": self._motion_request,
                "displacement_body_m": [float(v) for v in m.displacement_body_m],
                "yaw_rad": float(m.yaw_rad),
                "duration_s": float(m.duration_s),
                "t0_ns": self._t0_ns + int(round(m.t0_s * 1e9)),
                "yaw0_rad": float(m.yaw0_rad),
            }
        return snap

    def resume(self, snap: dict[str, object]) -> None:
        """Go on with the track of :meth:`checkpoint` (a tracker that was restarted in flight): at the
        first frame taken while the drone flies, a hand-over from the checkpoint's estimate carried
        forward by the motion under way, its covariance grown by the time since. ValueError names a
        checkpoint that does not fit."""
        self._resume = TrackCheckpoint.parse(snap, self.id)

    def _resume_handover(self) -> Outputs:
        c = self._resume
        assert c is not None
        if not self.flying:
            return Outputs()  # on the ground: the next pre-flight's hand-over starts the track
        self._resume = None
        now_ns = self._latest_stamp_ns
        age_s = max(0.0, (now_ns - c.stamp_ns) * 1e-9)
        pos, yaw, cov, yaw_var = c.position_m.copy(), c.yaw_rad, c.covariance.copy(), c.yaw_var_rad2
        left: tuple[F64, float, float, str] | None = None  # the motion's rest: world displacement, yaw, s, id
        m = c.motion
        if m is not None:  # its t0_s in seconds of the stamps' clock
            t_then, t_now = c.stamp_ns * 1e-9, now_ns * 1e-9
            f_then, f_now = m.progress(t_then), m.progress(t_now)
            pos = pos + m.world_displacement(f_now) - m.world_displacement(f_then)
            yaw = yaw + m.yaw_rad * (f_now - f_then)
            if f_now < 1.0:
                rest_s = max(0.0, m.t0_s + m.duration_s - t_now)
                rest = m.world_displacement(1.0) - m.world_displacement(f_now)
                left = (rest, m.yaw_rad * (1.0 - f_now), rest_s, c.motion_request)
            # the locomotion model's error over what it carried the estimate: 15 % of the way
            way = float(np.linalg.norm(m.world_displacement(f_now) - m.world_displacement(f_then)))
            cov = cov + np.eye(3) * (0.15 * way) ** 2
        # hover drift while nobody tracked (a Tello holds ~0.1 m/s at worst over its downward flow)
        cov = cov + np.eye(3) * (0.1 * age_s) ** 2
        yaw_var += math.radians(2.0 * age_s) ** 2
        self.resumed += 1
        log.warning(
            "drone %s: taking over track %s from the checkpoint %.1f s old (σ %.0f cm)",
            self.id,
            c.handover_id,
            age_s,
            100 * geometry.position_sigma_m(cov),
        )
        h = tracker_pb2.Handover(
            header=common_pb2.Header(stamp_ns=now_ns, frame_id="world"),
            drone_id=self.id,
            handover_id=c.handover_id,
            T_world_body=geometry.T_to_pose(geometry.body_pose(float(pos[0]), float(pos[1]), float(pos[2]), yaw)),
            covariance=[float(v) for v in cov.ravel()],
            yaw_var_rad2=yaw_var,
        )
        out = self.on_handover(h)
        self._resume_motion = left
        return out

    def on_cmd_sent(self, msg: drone_pb2.DroneCommand) -> None:
        if msg.request_id:
            self._seen.add(msg.request_id)
        motion = commands.commanded_motion(msg, self.config.takeoff_height_m)
        if motion is not None and not float(np.max(np.abs(motion.displacement_body_m))) <= MAX_COMMANDED_M:
            # drone_link sends no such command (the SDK's moves end at 5 m): a 1e15 m one moved the estimate
            d = motion.displacement_body_m
            raise ValueError(f"command {msg.request_id!r} sent moves {d} m: no Tello command does")
        if self.tracker is None or self.tracker.filter is None or motion is None:
            return
        self._motion_request = msg.request_id
        self.tracker.command(
            self.t_s(msg.header.stamp_ns), motion.displacement_body_m, motion.yaw_rad, duration_s=motion.duration_s
        )

    def on_ack(self, msg: drone_pb2.DroneCommandAck) -> None:
        if not msg.sent or msg.kind not in commands.MOTION_KINDS:
            return  # nothing that moves the drone was sent (a hover, a refusal, the video)
        if msg.request_id not in self._seen:
            raise ValueError(f"ack for a command the tracker never saw: request {msg.request_id!r} ({msg.sent!r})")
        self._seen.discard(msg.request_id)
        if self.tracker is not None and msg.request_id == self._motion_request:
            self.tracker.motion_done()
            self._motion_request = ""

    def on_render(self, request_id: str, view: RenderedView | None) -> Outputs:
        purpose = self._asked.pop(request_id, None)
        if purpose is None:
            raise ValueError(f"render answer for a stale request: {request_id!r} is not wanted any more")
        out = Outputs()
        if purpose == "anchor":
            if self.tracker is not None:
                self.tracker.deliver_render(view)
            return out
        h = self._handover
        if h is None or self.latest_image is None or self.intrinsics is None:
            return out
        if view is None:  # the render failed: ask again
            return self._ask_handover_render()
        self._handover = None
        tr = DroneTracker(
            geometry.K_of(self.intrinsics), self.config.camera_in_body_m, self.config.params, seed=self.config.seed
        )
        tr.asynchronous_renders = True
        cov = np.asarray(h.covariance, dtype=np.float64)
        sigma = geometry.position_sigma_m(cov) if cov.size == 9 else 0.02
        yaw_sigma = math.sqrt(h.yaw_var_rad2) if h.yaw_var_rad2 > 0 else 0.01
        stamp = h.header.stamp_ns
        n3d = tr.handover(
            self.t_s(stamp),
            self.latest_image,
            geometry.pose_to_T(h.T_world_body),
            view.depth_m,
            sigma_m=max(sigma, 1e-3),
            yaw_sigma_rad=max(yaw_sigma, 1e-3),
            # on the seat the height reading is 0; a track taken over in flight has no take-off height
            height_m=math.nan if self.flying else 0.0,
        )
        log.info("drone %s: hand-over %s with %d features on the rover's 3-D points", self.id, h.handover_id, n3d)
        self.tracker, self.handover_id = tr, h.handover_id
        self._seen.clear()
        self._motion_request = ""
        left, self._resume_motion = self._resume_motion, None
        if left is not None:  # a resumed track: the command under way goes on in the locomotion model
            d_world, dyaw, rest_s, request_id = left
            yaw_now = tr.filter.yaw if tr.filter is not None else 0.0
            c, s_ = math.cos(yaw_now), math.sin(yaw_now)
            d_body = np.array([c * d_world[0] + s_ * d_world[1], -s_ * d_world[0] + c * d_world[1], d_world[2]])
            tr.command(self.t_s(stamp), d_body, dyaw, duration_s=rest_s)
            self._motion_request = request_id
            self._seen.add(request_id)
        est = tr.estimate()
        out.poses.append(self.pose_msg(est, stamp))
        return out

    def on_detection(self, det_world: F64, depth_m: float, stamp_ns: int) -> Outputs:
        out = Outputs()
        if self.tracker is None or self.tracker.filter is None:
            return out
        est = self.tracker.on_rover_detection(self.t_s(stamp_ns), det_world, depth_m)
        out.poses.append(self.pose_msg(est, stamp_ns))
        return out

    # -- outputs ------------------------------------------------------------------------------
    def pose_msg(self, est: Estimate, stamp_ns: int) -> tracker_pb2.TrackedPose:
        msg = tracker_pb2.TrackedPose(
            header=common_pb2.Header(stamp_ns=stamp_ns, frame_id="world"),
            drone_id=self.id,
            position_m=geometry.vec3(est.position_m),
            yaw_rad=est.yaw_rad,
            T_world_body=geometry.T_to_pose(est.T_world_body),
            covariance=[float(v) for v in est.covariance.ravel()],
            yaw_var_rad2=est.yaw_var,
            vo_used=est.vo_used,
            rover_used=est.rover_used,
            vo_features=est.vo.n_inliers if est.vo is not None else 0,
            lost=est.lost,
            handover_id=self.handover_id,
            vo_anchored=bool(est.vo is not None and est.vo.anchored),
        )
        tr = self.tracker
        if est.vo is not None and est.vo.T_world_camera is not None and tr is not None:
            msg.vo_position_m.CopyFrom(geometry.vec3((est.vo.T_world_camera @ tr.T_camera_body)[:3, 3]))
        return msg


class TrackerPipeline:
    """Every configured drone's track and the rover-side drone detector."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        ids = itertools.count(1)
        self.drones = {d: DroneTrackPipeline(d, self.config, ids) for d in self.config.drone_ids}
        self.detector: DroneDetector | None = None
        self.rover_intrinsics: common_pb2.CameraIntrinsics | None = None
        # a hand-over means the drone sits on the deck, out of the rover camera's view: the next rover
        # frame is the detector's background (the room may have changed since: a new session, a
        # simulator reset to another world, furniture moved)
        self._relearn_background = False

    def drone(self, drone_id: str) -> DroneTrackPipeline:
        try:
            return self.drones[drone_id]
        except KeyError:
            raise ValueError(
                f"unknown drone {drone_id!r}: this tracker tracks {', '.join(self.drones) or 'none'}"
            ) from None

    def on_handover(self, msg: tracker_pb2.Handover, drone_id: str | None = None) -> Outputs:
        """``drone_id``: the drone the key names (the message's own id when None)."""
        did = drone_id if drone_id is not None else msg.drone_id
        if msg.drone_id and msg.drone_id != did:
            raise ValueError(f"hand-over names drone {msg.drone_id!r} but came for drone {did!r}")
        out = self.drone(did).on_handover(msg)
        self._relearn_background = True
        return out

    def on_video(self, drone_id: str, msg: drone_pb2.DroneVideoFrame) -> Outputs:
        return self.drone(drone_id).on_video(msg)

    def on_state(self, drone_id: str, msg: drone_pb2.DroneState) -> None:
        self.drone(drone_id).on_state(msg)

    def on_cmd_sent(self, drone_id: str, msg: drone_pb2.DroneCommand) -> None:
        self.drone(drone_id).on_cmd_sent(msg)

    def on_ack(self, drone_id: str, msg: drone_pb2.DroneCommandAck) -> None:
        self.drone(drone_id).on_ack(msg)

    def on_render(self, ask: RenderAsk, view: RenderedView | None) -> Outputs:
        return self.drone(ask.drone_id).on_render(ask.request_id, view)

    def on_rgbd(self, msg: rover_pb2.RgbdFrame) -> Outputs:
        return self.fuse(msg, self.detect(msg))

    def detect(self, msg: rover_pb2.RgbdFrame) -> Detection | None:
        """The drone in one rover frame (the detector's state only: the live service calls this from
        one thread, outside the lock the tracks need)."""
        rgb, depth, T = rgbd_arrays(msg)
        geometry.check_intrinsics(msg.intrinsics)
        if self.detector is None or self.rover_intrinsics != msg.intrinsics or self._relearn_background:
            self.detector = DroneDetector(geometry.K_of(msg.intrinsics))  # its first frame is the background
            self.rover_intrinsics = msg.intrinsics
            self._relearn_background = False
        return self.detector.detect(rgb, depth, T)

    def fuse(self, msg: rover_pb2.RgbdFrame, det: Detection | None) -> Outputs:
        """The ``DroneDetection`` of ``msg`` and, when the drone was found, the nearest track's update."""
        out = Outputs()
        d = tracker_pb2.DroneDetection(
            header=common_pb2.Header(stamp_ns=msg.header.stamp_ns, frame_id="world"),
            rover_id=msg.rover_id or self.config.rover_id,
            detected=det is not None,
        )
        out.detections.append(d)
        if det is None:
            return out
        d.u_min, d.v_min, d.u_max, d.v_max = det.box
        d.depth_m, d.score = det.depth_m, det.score
        d.position_world_m.CopyFrom(geometry.vec3(det.position_world_m))
        d.position_camera_m.CopyFrom(geometry.vec3(det.position_camera_m))
        # one rover sees one drone at a time here: it is the nearest track's
        best, best_d = None, math.inf
        for track in self.drones.values():
            if track.tracker is None or track.tracker.filter is None:
                continue
            dist = float(np.linalg.norm(track.tracker.filter.position - det.position_world_m))
            if dist < best_d:
                best, best_d = track, dist
        if best is not None:
            out.extend(best.on_detection(det.position_world_m, det.depth_m, msg.header.stamp_ns))
        return out
