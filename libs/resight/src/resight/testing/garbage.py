"""Hypothesis strategies for garbage of the right type: messages a service may be sent that parse as what
it takes but hold nonsense (issue 16, item 6). Every service's garbage tests draw from these.

- :func:`parsed`: random bytes that happen to parse as the message type (arbitrary fields, unknown
  enum values, unknown fields);
- :data:`weird_floats`: NaN, ±inf, huge, tiny and negative zero besides ordinary floats;
- :func:`intrinsics`, :func:`images`, :func:`poses`, :func:`rgbd_frames`: the targeted kinds — zero and
  huge sizes, width/height that disagree with the data, empty and undecodable images, unknown
  encodings, non-finite or zero quaternions.
"""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np
from google.protobuf.message import DecodeError, Message
from hypothesis import strategies as st

from resight import geometry
from resight.v1 import common_pb2, rover_pb2

M = TypeVar("M", bound=Message)

weird_floats = st.one_of(
    st.floats(),
    st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0, 1e308, -1e308, 5e-324, 1e-300, 2.0**63, 1e15]),
)
sizes = st.one_of(st.integers(0, 4), st.sampled_from([0, 1, 8, 9, 64, 2**31 - 1, 2**32 - 1, 8193]))


def parsed(msg_type: type[M], max_size: int = 200) -> st.SearchStrategy[M]:
    """Messages of ``msg_type`` whose content is arbitrary: random bytes that parse as one."""

    def parse(b: bytes) -> M | None:
        try:
            return msg_type.FromString(b)
        except DecodeError:
            return None

    return st.binary(max_size=max_size).map(parse).filter(lambda m: m is not None)  # type: ignore[return-value]


def valid_intrinsics(width: int = 8, height: int = 6) -> common_pb2.CameraIntrinsics:
    return geometry.intrinsics(width, height, 10.0, 10.0, width / 2, height / 2)


@st.composite
def intrinsics(draw: st.DrawFn) -> common_pb2.CameraIntrinsics:
    """Intrinsics that are often wrong: sizes zero or huge, focal lengths and centres non-finite."""
    if draw(st.booleans()):
        return valid_intrinsics()
    return common_pb2.CameraIntrinsics(
        width=draw(sizes),
        height=draw(sizes),
        fx=draw(weird_floats),
        fy=draw(weird_floats),
        cx=draw(weird_floats),
        cy=draw(weird_floats),
    )


ENCODINGS = ["rgb8", "mono8", "16UC1", "32FC1", "jpeg", "png", "h264", "", "bgr8", "rgb8;x"]


@st.composite
def images(draw: st.DrawFn, encoding: str | None = None, width: int = 8, height: int = 6) -> common_pb2.Image:
    """Images whose size, encoding and data often disagree (the right ones too)."""
    enc = encoding if encoding is not None and draw(st.booleans()) else draw(st.sampled_from(ENCODINGS))
    w, h = (width, height) if draw(st.booleans()) else (draw(sizes), draw(sizes))
    bpp = {"rgb8": 3, "mono8": 1, "16UC1": 2, "32FC1": 4}.get(enc, 1)
    n = w * h * bpp if w * h * bpp < 10_000 else 0
    data = draw(
        st.one_of(
            st.just(b""),
            st.binary(max_size=64),
            st.just(bytes(n)),  # the size the header says
            st.just(bytes(max(0, n - 1))),  # one short
            st.just(bytes(n + bpp)),  # one pixel more
            st.just(b"\xff\xd8\xff\xe0garbage"),  # a JPEG's start, then nothing
            st.just(b"\x89PNG\r\n\x1a\ngarbage"),
        )
    )
    return common_pb2.Image(width=w, height=h, encoding=enc, data=data)


@st.composite
def poses(draw: st.DrawFn) -> common_pb2.Pose:
    """Poses that are often singular or not finite."""
    if draw(st.booleans()):
        return geometry.T_to_pose(np.eye(4))
    q = draw(st.one_of(st.tuples(*[weird_floats] * 4), st.just((0.0, 0.0, 0.0, 0.0))))
    p = draw(st.tuples(*[weird_floats] * 3))
    return common_pb2.Pose(
        position_m=common_pb2.Vec3(x=p[0], y=p[1], z=p[2]),
        orientation=common_pb2.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
    )


def valid_rgbd_frame(width: int = 8, height: int = 6, depth_mm: int = 1500, stamp_ns: int = 1) -> rover_pb2.RgbdFrame:
    """A small valid RgbdFrame: grey colour, constant 16-bit depth in millimetres, identity pose."""
    intr = valid_intrinsics(width, height)
    return rover_pb2.RgbdFrame(
        header=common_pb2.Header(stamp_ns=stamp_ns, frame_id="rover/0/camera"),
        rover_id="0",
        color=geometry.image_msg(np.full((height, width, 3), 128, np.uint8), "rgb8"),
        depth=geometry.image_msg(np.full((height, width), depth_mm, np.uint16), "16UC1"),
        depth_scale=1000.0,
        intrinsics=intr,
        odom_T_world_camera=geometry.T_to_pose(np.eye(4)),
    )


@st.composite
def rgbd_frames(draw: st.DrawFn) -> rover_pb2.RgbdFrame:
    """RgbdFrames of the right type, parts of them garbage (each part valid or not, independently)."""
    if draw(st.booleans()):
        return draw(parsed(rover_pb2.RgbdFrame))
    msg = valid_rgbd_frame()
    if draw(st.booleans()):
        msg.intrinsics.CopyFrom(draw(intrinsics()))
    if draw(st.booleans()):
        msg.color.CopyFrom(draw(images("rgb8")))
    if draw(st.booleans()):
        msg.depth.CopyFrom(draw(images("16UC1")))
    if draw(st.booleans()):
        msg.depth_scale = draw(weird_floats)
    if draw(st.booleans()):
        msg.odom_T_world_camera.CopyFrom(draw(poses()))
    if draw(st.booleans()):
        msg.ClearField("odom_T_world_camera")
    if draw(st.booleans()):
        msg.rover_id = draw(st.sampled_from(["", "1", "x/y", "0"]))
    return msg
