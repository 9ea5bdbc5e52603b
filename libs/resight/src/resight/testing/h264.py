"""A Tello-like H.264 stream for tests: libx264 (ultrafast, zerolatency, one thread), a key frame every
``gop`` units with SPS/PPS repeated before it, one Annex B access unit per picture, in order."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import numpy.typing as npt


class H264Stream:
    """``encode(rgb)`` → the next access unit. ``bit_rate`` (bits/s) or ``crf`` (quality) as given,
    else libx264's defaults."""

    def __init__(
        self, width: int, height: int, *, gop: int, fps: int = 30, bit_rate: int | None = None, crf: int | None = None
    ) -> None:
        import av

        ctx = av.CodecContext.create("libx264", "w")
        ctx.width, ctx.height, ctx.pix_fmt = width, height, "yuv420p"
        ctx.time_base, ctx.framerate = Fraction(1, fps), Fraction(fps, 1)
        if bit_rate is not None:
            ctx.bit_rate = bit_rate
        options = {
            "preset": "ultrafast",
            "tune": "zerolatency",
            "x264-params": f"keyint={gop}:min-keyint={gop}:scenecut=0:repeat-headers=1:threads=1",
        }
        if crf is not None:
            options["crf"] = str(crf)
        ctx.options = options
        self._av, self._ctx, self._pts = av, ctx, 0

    def encode(self, rgb: npt.NDArray[np.uint8]) -> bytes:
        f = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb, dtype=np.uint8), format="rgb24")
        f.pts = self._pts
        self._pts += 1
        return b"".join(bytes(p) for p in self._ctx.encode(f))
