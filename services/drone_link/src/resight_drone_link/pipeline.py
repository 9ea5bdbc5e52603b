"""drone_link's one composition, pure: a Tello's state in SI units → ``DroneState``, an H.264 access unit
(or a decoded frame) → ``DroneVideoFrame``, a ``DroneCommand`` → the SDK text to send
(:mod:`resight_drone_link.safety`) and the drone's answer → the command's outcome (and whether the drone
now flies). The live service (:mod:`resight_drone_link.service`) and the lock-step evaluation both run
these.
"""

from __future__ import annotations

import io
import math

import numpy as np
import numpy.typing as npt
from PIL import Image
from resight import geometry
from resight.v1 import common_pb2, drone_pb2

from resight_drone_link import safety
from resight_drone_link.tello_text import StateSample

Outcome = drone_pb2.DroneCommandAck.Outcome


def state_message(
    drone_id: str,
    sample: StateSample | None,
    *,
    flying: bool,
    stale: bool,
    stamp_ns: int,
    bad_datagrams: int = 0,
) -> drone_pb2.DroneState:
    """The DroneState of one state sample (None: nothing received yet) taken at ``stamp_ns``."""
    msg = drone_pb2.DroneState(drone_id=drone_id, flying=flying, bad_datagrams=bad_datagrams)
    msg.header.frame_id = f"drone/{drone_id}/body"
    msg.header.stamp_ns = stamp_ns
    if sample is None:
        msg.stale = True
        msg.tof_m = msg.height_m = msg.baro_m = msg.temperature_c = math.nan
        msg.flight_time_s = msg.battery_pct = math.nan
        return msg
    s = sample
    msg.stale = stale
    msg.pitch_rad, msg.roll_rad, msg.yaw_rad = s.pitch_rad, s.roll_rad, s.yaw_rad
    msg.velocity_mps.CopyFrom(geometry.vec3(s.velocity_mps))
    msg.acceleration_mps2.CopyFrom(geometry.vec3(s.acceleration_mps2))
    msg.tof_m, msg.height_m, msg.battery_pct = s.tof_m, s.height_m, s.battery_pct
    msg.baro_m, msg.flight_time_s, msg.temperature_c = s.baro_m, s.flight_time_s, s.temperature_c
    return msg


def video_message(
    drone_id: str,
    seq: int,
    rgb: npt.NDArray[np.uint8],
    intrinsics: common_pb2.CameraIntrinsics,
    *,
    stamp_ns: int,
    encoding: str = "jpeg",
    jpeg_quality: int = 85,
) -> drone_pb2.DroneVideoFrame:
    """A decoded RGB frame as a DroneVideoFrame (JPEG or rgb8) with the camera's intrinsics."""
    msg = drone_pb2.DroneVideoFrame(drone_id=drone_id, seq=seq)
    msg.header.stamp_ns = stamp_ns
    msg.header.frame_id = f"drone/{drone_id}/camera"
    msg.intrinsics.CopyFrom(intrinsics)
    h, w = rgb.shape[:2]
    if encoding == "jpeg":
        # Pillow's libjpeg(-turbo) and its quality scale (OpenCV's too): the drone link loads no OpenCV
        buf = io.BytesIO()
        Image.fromarray(np.ascontiguousarray(rgb, np.uint8), "RGB").save(buf, "JPEG", quality=int(jpeg_quality))
        msg.image.CopyFrom(common_pb2.Image(width=w, height=h, encoding="jpeg", data=buf.getvalue()))
    else:
        msg.image.CopyFrom(geometry.image_msg(rgb, "rgb8"))
    return msg


def h264_message(
    drone_id: str,
    seq: int,
    unit: bytes,
    intrinsics: common_pb2.CameraIntrinsics,
    *,
    keyframe: bool,
    stamp_ns: int,
) -> drone_pb2.DroneVideoFrame:
    """One H.264 access unit as the drone sent it (Annex B, undecoded) as a DroneVideoFrame: the
    picture size is the intrinsics' (the decoder checks it), ``seq`` counts units without gaps."""
    msg = drone_pb2.DroneVideoFrame(drone_id=drone_id, seq=seq, keyframe=keyframe)
    msg.header.stamp_ns = stamp_ns
    msg.header.frame_id = f"drone/{drone_id}/camera"
    msg.intrinsics.CopyFrom(intrinsics)
    msg.image.CopyFrom(common_pb2.Image(width=intrinsics.width, height=intrinsics.height, encoding="h264", data=unit))
    return msg


def ack_message(
    drone_id: str,
    cmd: drone_pb2.DroneCommand,
    outcome: int,
    *,
    stamp_ns: int,
    error: str = "",
    sent: str = "",
    duration_s: float = 0.0,
) -> drone_pb2.DroneCommandAck:
    """The acknowledgement of ``cmd`` once it ended (or was refused): the outcome, why, what was sent."""
    return drone_pb2.DroneCommandAck(
        header=common_pb2.Header(stamp_ns=stamp_ns, frame_id=f"drone/{drone_id}/body"),
        drone_id=drone_id,
        request_id=cmd.request_id,
        kind=cmd.kind,
        outcome=outcome,  # type: ignore[arg-type]
        error=error,
        sent=sent,
        duration_s=duration_s,
    )


def outcome_of(plan: safety.Plan, reply_outcome: str, reply_text: str, flying: bool) -> tuple[int, str, bool]:
    """(Outcome, error text, flying afterwards) of the drone's answer to ``plan``'s SDK text:
    ``reply_outcome`` is "ok", "error", "timeout" or "interrupted" (:class:`resight_drone_link.port.Reply`)."""
    if reply_outcome == "ok":
        if plan.text == "takeoff":
            flying = True
        elif plan.text == "land":
            flying = False
        return Outcome.OUTCOME_OK, "", flying
    if reply_outcome == "timeout":
        return Outcome.OUTCOME_TIMEOUT, f"'{plan.text}': {reply_text}", flying
    if reply_outcome == "interrupted":
        return Outcome.OUTCOME_FAILED, f"'{plan.text}': {reply_text}", flying
    if "motor stop" in reply_text.lower():
        flying = False  # the Tello's answer to a command while its motors are off: it is on the ground
    return Outcome.OUTCOME_FAILED, f"'{plan.text}': drone answered {reply_text!r}", flying
