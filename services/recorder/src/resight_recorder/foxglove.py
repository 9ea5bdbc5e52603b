"""Foxglove-schema companions of resight messages, so a recording opens in Foxglove as it is.

Pure functions: a decoded resight message in, ``[(topic suffix, foxglove message)]`` out.

| resight message | companion topics |
|---|---|
| ``RgbdFrame`` | ``<key>/foxglove/color`` (RawImage), ``<key>/foxglove/depth`` (RawImage) |
| ``DroneVideoFrame`` | ``<key>/foxglove/image`` (RawImage, CompressedImage for jpeg/png, CompressedVideo for h264) |
| ``RoverPose`` | ``<key>/foxglove/pose`` (PoseInFrame of ``T_world_base``) |
| ``TrackedPose``, ``TruthPose`` | ``<key>/foxglove/pose`` (PoseInFrame of ``T_world_body``) |
"""

from __future__ import annotations

from collections.abc import Callable

from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.CompressedVideo_pb2 import CompressedVideo
from foxglove_schemas_protobuf.Pose_pb2 import Pose as FoxPose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion as FoxQuaternion
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.message import Message
from google.protobuf.timestamp_pb2 import Timestamp
from resight.v1 import common_pb2, drone_pb2, rover_pb2, sim_pb2, tracker_pb2

FOXGLOVE = "foxglove"
Derived = list[tuple[str, Message]]


def _stamp(stamp_ns: int) -> Timestamp:
    return Timestamp(seconds=stamp_ns // 1_000_000_000, nanos=stamp_ns % 1_000_000_000)


def raw_image(img: common_pb2.Image, header: common_pb2.Header) -> Message:
    """A resight Image as foxglove.RawImage (raw encodings), foxglove.CompressedImage (jpeg/png) or
    foxglove.CompressedVideo (h264: one Annex B access unit, as Foxglove's video panel wants it)."""
    if img.encoding == "h264":
        return CompressedVideo(
            timestamp=_stamp(header.stamp_ns), frame_id=header.frame_id, data=img.data, format="h264"
        )
    if img.encoding in ("jpeg", "png"):
        return CompressedImage(
            timestamp=_stamp(header.stamp_ns), frame_id=header.frame_id, data=img.data, format=img.encoding
        )
    return RawImage(
        timestamp=_stamp(header.stamp_ns),
        frame_id=header.frame_id,
        width=img.width,
        height=img.height,
        encoding=img.encoding,
        step=img.step,
        data=img.data,
    )


def pose_in_frame(pose: common_pb2.Pose, header: common_pb2.Header) -> PoseInFrame:
    p, q = pose.position_m, pose.orientation
    return PoseInFrame(
        timestamp=_stamp(header.stamp_ns),
        frame_id=header.frame_id or "world",
        pose=FoxPose(
            position=Vector3(x=p.x, y=p.y, z=p.z), orientation=FoxQuaternion(x=q.x, y=q.y, z=q.z, w=q.w)
        ),
    )


def _rgbd(m: Message) -> Derived:
    assert isinstance(m, rover_pb2.RgbdFrame)
    out: Derived = []
    if m.color.data:
        out.append(("color", raw_image(m.color, m.header)))
    if m.depth.data:
        out.append(("depth", raw_image(m.depth, m.header)))
    return out


def _video(m: Message) -> Derived:
    assert isinstance(m, drone_pb2.DroneVideoFrame)
    return [("image", raw_image(m.image, m.header))] if m.image.data else []


def _rover_pose(m: Message) -> Derived:
    assert isinstance(m, rover_pb2.RoverPose)
    return [("pose", pose_in_frame(m.T_world_base, m.header))]


def _tracked(m: Message) -> Derived:
    assert isinstance(m, tracker_pb2.TrackedPose)
    return [("pose", pose_in_frame(m.T_world_body, m.header))]


def _truth(m: Message) -> Derived:
    assert isinstance(m, sim_pb2.TruthPose)
    return [("pose", pose_in_frame(m.T_world_body, m.header))]


CONVERTERS: dict[str, tuple[type[Message], Callable[[Message], Derived]]] = {
    "resight.v1.RgbdFrame": (rover_pb2.RgbdFrame, _rgbd),
    "resight.v1.DroneVideoFrame": (drone_pb2.DroneVideoFrame, _video),
    "resight.v1.RoverPose": (rover_pb2.RoverPose, _rover_pose),
    "resight.v1.TrackedPose": (tracker_pb2.TrackedPose, _tracked),
    "resight.v1.TruthPose": (sim_pb2.TruthPose, _truth),
}


def derived_topic(key: str, suffix: str) -> str:
    """Topic of a companion channel (an MCAP topic name, not a bus key: nothing publishes on it)."""
    return f"{key}/{FOXGLOVE}/{suffix}"


def companions(schema: str, payload: bytes) -> Derived:
    """Foxglove companions of a payload of message ``schema`` (empty when there are none)."""
    conv = CONVERTERS.get(schema)
    if conv is None:
        return []
    cls, fn = conv
    msg = cls()
    msg.ParseFromString(payload)
    return fn(msg)
