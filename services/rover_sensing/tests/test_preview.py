"""The rover camera's preview for viewers: compressed, scaled, exact in depth where it keeps a pixel,
rate-limited, and made only while someone subscribes."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import cv2
import numpy as np
import pytest
from resight import geometry
from resight.bus import keys
from resight.bus.channels import FifoChannel
from resight.bus.node import Node
from resight.testing.bus import wait_until
from resight.v1 import common_pb2, rover_pb2
from resight_rover_sensing.preview import PreviewPublisher, preview_frame

W, H = 640, 480


def raw_frame(seq: int = 1) -> rover_pb2.RgbdFrame:
    rng = np.random.default_rng(seq)
    rgb = cv2.GaussianBlur(rng.integers(0, 255, (H, W, 3), dtype=np.uint8), (0, 0), 3)
    depth = rng.integers(300, 6000, (H, W), dtype=np.uint16)
    depth[100:140, 200:260] = 0  # a hole
    return rover_pb2.RgbdFrame(
        header=common_pb2.Header(stamp_ns=123_000 + seq, frame_id="rover/0/camera"),
        rover_id="0",
        seq=seq,
        intrinsics=geometry.intrinsics(W, H, 525.0, 525.0, 319.5, 239.5),
        color=geometry.image_msg(rgb, "rgb8"),
        depth=geometry.image_msg(depth, "16UC1"),
        depth_scale=1000.0,
    )


def test_preview_is_compressed_scaled_and_exact_in_depth() -> None:
    raw = raw_frame(3)
    p = preview_frame(raw, max_side_px=640, depth_max_side_px=320, jpeg_quality=80)
    assert (p.header.stamp_ns, p.seq, p.depth_scale) == (raw.header.stamp_ns, 3, 1000.0)
    assert p.color.encoding == "jpeg" and p.depth.encoding == "png"
    assert p.ByteSize() < raw.ByteSize() / 4  # random depth compresses badly; a room far better
    rgb = np.asarray(geometry.image_array(p.color), np.float64)  # decoded back to RGB
    truth = np.asarray(geometry.image_array(raw.color), np.float64)
    assert rgb.shape == (H, W, 3) and float(np.abs(rgb - truth).mean()) < 4.0
    depth = np.asarray(geometry.image_array(p.depth))
    assert depth.dtype == np.uint16 and depth.shape == (H // 2, W // 2)
    np.testing.assert_array_equal(depth, np.asarray(geometry.image_array(raw.depth))[::2, ::2])
    # a smaller colour preview carries its own intrinsics (pixel centres stay centres)
    q = preview_frame(raw, max_side_px=320)
    assert (q.color.width, q.color.height) == (320, 240)
    assert (q.intrinsics.width, q.intrinsics.fx, q.intrinsics.cx) == (320, 262.5, 159.5)
    bad = rover_pb2.RgbdFrame()
    bad.CopyFrom(raw)
    bad.depth.encoding = "32FC1"
    with pytest.raises(ValueError, match="16UC1 depth"):
        preview_frame(bad)


def test_previews_only_while_watched_and_at_most_hz(make_node: Callable[..., Node]) -> None:
    rover, viewer = make_node(), make_node()
    pub = rover.publisher(keys.rover_preview("0"), rover_pb2.RgbdFrame)
    prev = PreviewPublisher(pub, hz=5.0)
    stop = threading.Event()

    def camera() -> None:  # 30 Hz of raw frames offered
        seq = 0
        while not stop.wait(1 / 30):
            seq += 1
            prev.offer(raw_frame(seq % 7 + 1))

    t = threading.Thread(target=camera, daemon=True)
    t.start()
    try:
        assert wait_until(lambda: prev.skipped_unwatched >= 20, 5.0)
        assert prev.sent == 0  # nobody subscribed: nothing encoded, nothing sent
        got: list[float] = []
        viewer.subscribe(
            keys.rover_preview("0"),
            rover_pb2.RgbdFrame,
            lambda m, _k: got.append(time.monotonic()),
            channel=FifoChannel(64),
        )
        assert wait_until(lambda: len(got) >= 11, 10.0)
        span = got[-1] - got[0]
        assert 10 / span < 5.5, f"{len(got)} previews in {span:.2f} s"  # at most 5 Hz (+ jitter)
    finally:
        stop.set()
        t.join()
        prev.close()
