"""RGB-D sources behind one interface (``RgbdSource``): the simulator over the bus, a TUM folder,
an Intel RealSense (optional: ``pyrealsense2`` is not installed by default)."""

from __future__ import annotations

import logging
from typing import Protocol

import numpy as np
from resight.bus import keys
from resight.bus.channels import Closed, RingChannel
from resight.bus.node import Node
from resight.geometry import check_intrinsics, image_array, pose_to_T
from resight.v1 import common_pb2, rover_pb2

from resight_rover_sensing.tum import RgbdSample, TumFolder, check_depth_image

log = logging.getLogger(__name__)

__all__ = ["RgbdSource", "RgbdSample", "SimCameraSource", "TumFolder", "RealSenseSource", "sample_from_frame"]


class RgbdSource(Protocol):
    @property
    def exhausted(self) -> bool: ...

    def read(self, timeout_s: float) -> RgbdSample | None:
        """The next frame, or None when none came within ``timeout_s`` (or the source ended)."""
        ...

    def close(self) -> None: ...


def sample_from_frame(msg: rover_pb2.RgbdFrame) -> RgbdSample:
    """An RgbdSample of an RgbdFrame; ValueError naming what is wrong (size, type, scale)."""
    intr = msg.intrinsics
    check_intrinsics(intr)
    rgb = np.asarray(image_array(msg.color))
    if rgb.shape != (intr.height, intr.width, 3) or rgb.dtype != np.uint8:
        raise ValueError(f"colour is {rgb.shape} {rgb.dtype}, intrinsics say {intr.width}x{intr.height} rgb8")
    raw = np.asarray(image_array(msg.depth))
    check_depth_image(raw, intr, f"RgbdFrame seq {msg.seq}")
    if not 1e-3 <= msg.depth_scale <= 1e9:  # units a metre; 5e-324 made every depth infinite, NaN none
        raise ValueError(f"RgbdFrame seq {msg.seq}: depth_scale must be 1e-3..1e9 units a metre, got {msg.depth_scale}")
    depth_m = (raw.astype(np.float32) / np.float32(msg.depth_scale)).astype(np.float32)
    odom = pose_to_T(msg.odom_T_world_camera) if msg.HasField("odom_T_world_camera") else None
    return RgbdSample(
        msg.header.stamp_ns * 1e-9,
        np.ascontiguousarray(rgb),
        depth_m,
        np.ascontiguousarray(raw),
        msg.depth_scale,
        intr,
        None,
        odom,
        color_image=_as_sent(msg.color, "rgb8", 3),
        depth_image=_as_sent(msg.depth, "16UC1", 2),
    )


def _as_sent(img: common_pb2.Image, encoding: str, pixel_bytes: int) -> common_pb2.Image | None:
    """``img`` itself when it is laid out as ``geometry.image_msg`` lays out the array read from it (raw
    ``encoding``, rows unpadded; its size already checked), so the frame is republished without
    re-encoding; None: re-encode from the array."""
    if img.encoding != encoding or img.step != img.width * pixel_bytes:
        return None
    return img


class SimCameraSource:
    """The simulator's raw rover camera (``keys.sim_camera``); keeps only the newest frame."""

    def __init__(self, node: Node, rover_id: str) -> None:
        self._ch: RingChannel[rover_pb2.RgbdFrame] = RingChannel(1)
        self.rejected = 0
        node.subscribe(keys.sim_camera(rover_id), rover_pb2.RgbdFrame, self._on_frame)

    def _on_frame(self, msg: rover_pb2.RgbdFrame, _key: str) -> None:
        self._ch.put(msg)

    @property
    def exhausted(self) -> bool:
        return self._ch.closed

    def read(self, timeout_s: float) -> RgbdSample | None:
        try:
            msg = self._ch.get(timeout_s)
        except Closed:
            return None
        if msg is None:
            return None
        try:
            return sample_from_frame(msg)
        except ValueError as exc:
            self.rejected += 1
            if self.rejected == 1:  # a stream of bad frames floods no log: the later ones only counted
                log.warning("simulated camera frame rejected (further ones only counted): %s", exc)
            return None

    def close(self) -> None:
        self._ch.close()


class RealSenseSource:
    """An Intel RealSense (colour + aligned depth) through pyrealsense2 — an optional extra."""

    def __init__(self, width: int = 640, height: int = 480, fps: int = 30) -> None:
        try:
            import pyrealsense2 as rs  # type: ignore[import-not-found]
        except ImportError:
            raise RuntimeError("the RealSense source needs pyrealsense2 (pip install pyrealsense2)") from None
        self._rs = rs
        self._pipe = rs.pipeline()
        cfg = rs.config()
        cfg.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
        cfg.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
        profile = self._pipe.start(cfg)
        self.depth_scale = 1.0 / profile.get_device().first_depth_sensor().get_depth_scale()
        self._align = rs.align(rs.stream.color)
        vp = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self.intrinsics = common_pb2.CameraIntrinsics(
            width=vp.width, height=vp.height, fx=vp.fx, fy=vp.fy, cx=vp.ppx, cy=vp.ppy
        )
        self._closed = False

    @property
    def exhausted(self) -> bool:
        return self._closed

    def read(self, timeout_s: float) -> RgbdSample | None:
        ok, frames = self._pipe.try_wait_for_frames(int(timeout_s * 1000))
        if not ok:
            return None
        frames = self._align.process(frames)
        rgb = np.asanyarray(frames.get_color_frame().get_data()).copy()
        raw = np.asanyarray(frames.get_depth_frame().get_data()).copy()
        depth_m = (raw.astype(np.float32) / np.float32(self.depth_scale)).astype(np.float32)
        return RgbdSample(frames.get_timestamp() * 1e-3, rgb, depth_m, raw, self.depth_scale, self.intrinsics)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._pipe.stop()
