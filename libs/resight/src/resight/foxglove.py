"""Foxglove-schema companions of resight messages, so a recording (``resight record``) and the live
stream (``services/foxglove_bridge``) open in Foxglove as they are.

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
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.CompressedVideo_pb2 import CompressedVideo
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.Pose_pb2 import Pose as FoxPose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion as FoxQuaternion
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.descriptor_pb2 import FileDescriptorProto, FileDescriptorSet
from google.protobuf.message import Message
from google.protobuf.timestamp_pb2 import Timestamp

from resight.v1 import common_pb2, drone_pb2, rover_pb2, sim_pb2, tracker_pb2

FOXGLOVE = "foxglove"
POINT_DTYPE = np.dtype([("xyz", "<f4", (3,)), ("rgb", "u1", (3,))])  # 15 bytes, no padding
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
    return PoseInFrame(timestamp=_stamp(header.stamp_ns), frame_id=header.frame_id or "world", pose=fox_pose(pose))


def fox_pose(pose: common_pb2.Pose) -> FoxPose:
    p, q = pose.position_m, pose.orientation
    return FoxPose(position=Vector3(x=p.x, y=p.y, z=p.z), orientation=FoxQuaternion(x=q.x, y=q.y, z=q.z, w=q.w))


def frame_transform(pose: common_pb2.Pose, header: common_pb2.Header, child_frame_id: str) -> FrameTransform:
    """The transform ``T_parent_child`` (a pose ``T_world_body`` as the frame ``child_frame_id`` in
    ``header.frame_id``, "world" when empty), for Foxglove's 3-D panel's frame tree."""
    p, q = pose.position_m, pose.orientation
    return FrameTransform(
        timestamp=_stamp(header.stamp_ns),
        parent_frame_id=header.frame_id or "world",
        child_frame_id=child_frame_id,
        translation=Vector3(x=p.x, y=p.y, z=p.z),
        rotation=FoxQuaternion(x=q.x, y=q.y, z=q.z, w=q.w),
    )


def poses_in_frame(poses: list[FoxPose], stamp_ns: int, frame_id: str = "world") -> PosesInFrame:
    """A trajectory: the poses in order, oldest first (Foxglove draws it as a line)."""
    return PosesInFrame(timestamp=_stamp(stamp_ns), frame_id=frame_id, poses=poses)


def point_cloud(xyz_f32: bytes, rgb8: bytes, stamp_ns: int, frame_id: str = "world") -> PointCloud:
    """N points (N x 3 little-endian float32, metres) with their colours (N x 3 uint8, or empty) as one
    packed foxglove.PointCloud: x, y, z float32 then red, green, blue uint8, 15 bytes a point.
    Raises ValueError when the sizes disagree."""
    if len(xyz_f32) % 12:
        raise ValueError(f"points: {len(xyz_f32)} bytes is not a whole number of float32 x, y, z")
    n = len(xyz_f32) // 12
    if rgb8 and len(rgb8) != 3 * n:
        raise ValueError(f"colours: {len(rgb8)} bytes for {n} points (expected {3 * n})")
    packed = np.zeros(n, dtype=POINT_DTYPE)
    packed["xyz"] = np.frombuffer(xyz_f32, dtype="<f4").reshape(n, 3)
    if rgb8:
        packed["rgb"] = np.frombuffer(rgb8, dtype=np.uint8).reshape(n, 3)
    f32, u8 = PackedElementField.FLOAT32, PackedElementField.UINT8
    return PointCloud(
        timestamp=_stamp(stamp_ns),
        frame_id=frame_id,
        pose=FoxPose(position=Vector3(), orientation=FoxQuaternion(w=1.0)),
        point_stride=15,
        fields=[
            PackedElementField(name="x", offset=0, type=f32),
            PackedElementField(name="y", offset=4, type=f32),
            PackedElementField(name="z", offset=8, type=f32),
            PackedElementField(name="red", offset=12, type=u8),
            PackedElementField(name="green", offset=13, type=u8),
            PackedElementField(name="blue", offset=14, type=u8),
        ],
        data=packed.tobytes(),
    )


def file_descriptor_set(cls: type[Message]) -> bytes:
    """The serialized FileDescriptorSet of a message's file and everything it imports, dependencies
    first: the ``protobuf`` schema encoding of MCAP and of Foxglove's WebSocket protocol."""
    out = FileDescriptorSet()
    seen: set[str] = set()

    def add(fd: Any) -> None:  # a FileDescriptor (python or upb)
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        proto = FileDescriptorProto()
        fd.CopyToProto(proto)
        out.file.append(proto)

    add(cls.DESCRIPTOR.file)
    return out.SerializeToString()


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
