"""H.264 for the emulated Tello: PyAV's libx264 (ultrafast, zerolatency), Annex B byte stream,
a key frame every ``gop`` frames with SPS/PPS repeated before each one, cut into 1460-byte
datagrams like the real drone."""

from __future__ import annotations

from fractions import Fraction

import av
import numpy as np
import numpy.typing as npt

DATAGRAM_BYTES = 1460


class H264Encoder:
    def __init__(
        self, width: int = 960, height: int = 720, fps: int = 30, gop: int = 30, bitrate: int = 2_500_000
    ) -> None:
        self.width, self.height = width, height
        ctx = av.CodecContext.create("libx264", "w")
        ctx.width = width
        ctx.height = height
        ctx.pix_fmt = "yuv420p"
        ctx.time_base = Fraction(1, fps)
        ctx.framerate = Fraction(fps, 1)
        ctx.bit_rate = bitrate
        ctx.options = {
            "preset": "ultrafast",
            "tune": "zerolatency",
            "x264-params": f"keyint={gop}:min-keyint={gop}:scenecut=0:repeat-headers=1:threads=1",
        }
        self._ctx = ctx
        self._pts = 0

    def encode(self, image: npt.NDArray[np.uint8]) -> bytes:
        """One access unit (Annex B) for an H x W x 3 RGB frame, or for the YUV 4:2:0 planes of one
        ((3H/2) x W: Y, U, V, as ``World.render_i420`` gives them; swscale then has nothing to do)."""
        if image.shape == (self.height * 3 // 2, self.width):
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="yuv420p")
        elif image.shape == (self.height, self.width, 3):
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
        else:
            raise ValueError(
                f"frame must be {self.height}x{self.width}x3 RGB or {self.height * 3 // 2}x{self.width} I420, "
                f"got {image.shape}"
            )
        frame.pts = self._pts
        self._pts += 1
        return b"".join(bytes(p) for p in self._ctx.encode(frame))


def datagrams(access_unit: bytes, size: int = DATAGRAM_BYTES) -> list[bytes]:
    return [access_unit[i : i + size] for i in range(0, len(access_unit), size)]
