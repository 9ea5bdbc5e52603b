"""The rover camera for viewers (``keys.rover_preview``): the raw RGB-D frame (1.5 MB at 640 × 480) as a
compressed ``RgbdFrame`` — colour JPEG, depth a 16-bit PNG (lossless in millimetres) at half size,
nearest-neighbour — at most ``hz`` a second, and only while someone subscribes. A ground dashboard
over Wi-Fi then gets ~0.1 MB a frame at 10 Hz instead of 45 MB/s.

:func:`preview_frame` is pure; :class:`PreviewPublisher` runs it on its own thread, always on the
newest frame offered, so the frame loop never waits for an encoder.
"""

from __future__ import annotations

import logging
import threading
import time

import cv2
import numpy as np
from resight import geometry
from resight.bus.node import Publisher
from resight.v1 import common_pb2, rover_pb2

log = logging.getLogger(__name__)


def _scale(w: int, h: int, max_side: int) -> tuple[int, int]:
    s = min(1.0, max_side / max(w, h))
    return max(1, round(w * s)), max(1, round(h * s))


def preview_frame(
    frame: rover_pb2.RgbdFrame, *, max_side_px: int = 640, depth_max_side_px: int = 320, jpeg_quality: int = 80
) -> rover_pb2.RgbdFrame:
    """The compressed preview of a raw frame: header, seq, poses and depth scale kept; the intrinsics
    are the colour preview's. ValueError names a frame that cannot be previewed."""
    rgb = np.asarray(geometry.image_array(frame.color), np.uint8)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or frame.color.encoding not in ("rgb8", "bgr8"):
        raise ValueError(f"preview needs an rgb8/bgr8 colour image, got {frame.color.encoding!r} {rgb.shape}")
    if frame.depth.encoding != "16UC1":
        raise ValueError(f"preview needs 16UC1 depth, got {frame.depth.encoding!r}")
    depth = np.asarray(geometry.image_array(frame.depth), np.uint16)
    h, w = rgb.shape[:2]
    cw, ch = _scale(w, h, max_side_px)
    small = rgb if (cw, ch) == (w, h) else cv2.resize(rgb, (cw, ch), interpolation=cv2.INTER_AREA)
    bgr = small if frame.color.encoding == "bgr8" else cv2.cvtColor(small, cv2.COLOR_RGB2BGR)
    ok, jpg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    dh, dw = depth.shape
    zw, zh = _scale(dw, dh, depth_max_side_px)
    dsmall = depth if (zw, zh) == (dw, dh) else cv2.resize(depth, (zw, zh), interpolation=cv2.INTER_NEAREST)
    ok2, png = cv2.imencode(".png", dsmall, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not (ok and ok2):
        raise ValueError("preview encoding failed")
    out = rover_pb2.RgbdFrame()
    out.CopyFrom(frame)  # header, seq, poses, keyframe flag; the images are replaced below
    out.color.CopyFrom(common_pb2.Image(width=cw, height=ch, encoding="jpeg", data=jpg.tobytes()))
    out.depth.CopyFrom(common_pb2.Image(width=zw, height=zh, encoding="png", data=png.tobytes()))
    out.intrinsics.CopyFrom(geometry.scaled_intrinsics(frame.intrinsics, cw / w))
    return out


class PreviewPublisher:
    """Publishes :func:`preview_frame` of the newest offered frame at most ``hz`` a second, while the
    publisher has a subscriber. ``offer`` never blocks; ``sent`` / ``skipped_unwatched`` count."""

    def __init__(self, pub: Publisher[rover_pb2.RgbdFrame], hz: float, **encode: int) -> None:
        if not hz > 0:
            raise ValueError(f"preview rate must be > 0 Hz, got {hz}")
        self._pub, self._period, self._encode = pub, 1.0 / hz, encode
        self._cond = threading.Condition()
        self._latest: rover_pb2.RgbdFrame | None = None
        self._stop = False
        self.sent = 0
        self.skipped_unwatched = 0
        self._thread = threading.Thread(target=self._run, name="rover_sensing:preview", daemon=True)
        self._thread.start()

    def offer(self, frame: rover_pb2.RgbdFrame) -> None:
        with self._cond:
            self._latest = frame
            self._cond.notify()

    def _run(self) -> None:
        next_t = 0.0
        while True:
            with self._cond:
                while self._latest is None and not self._stop:
                    self._cond.wait()
                if self._stop:
                    return
                frame, self._latest = self._latest, None
            assert frame is not None
            if not self._pub.matched():
                self.skipped_unwatched += 1
                continue
            try:
                self._pub.put(preview_frame(frame, **self._encode))
                self.sent += 1
            except ValueError as exc:
                log.warning("rover preview not sent: %s", exc)
            now = time.monotonic()  # the next one a period after this one's slot (a new slot after a gap)
            next_t = next_t + self._period if now - next_t < self._period else now + self._period
            with self._cond:  # the rate limit, woken early only to stop
                self._cond.wait_for(lambda: self._stop, max(0.0, next_t - time.monotonic()))

    def close(self) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        self._thread.join(timeout=2.0)
