"""H.264 as the drone sends it: access units (Annex B) in, decoded frames out, decoded once by whoever
needs pixels (the tracker its luma, the dashboard a preview, drone_link one colour frame on request).

A unit that is lost (a gap in the frames' ``seq``) or that does not decode breaks every later unit
until the next key frame: :class:`H264Decoder` then withholds frames until a key frame comes, and
counts why (``gaps``, ``errors``, ``waiting``). A ``seq`` that goes back is another stream (drone_link
restarted): the decoder starts afresh (``restarts``). The decoder is FFmpeg's (PyAV), one thread.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

log = logging.getLogger(__name__)

U8 = npt.NDArray[np.uint8]

# NAL unit types (H.264 Table 7-1) that matter here
NAL_SLICE, NAL_IDR, NAL_SEI, NAL_SPS, NAL_PPS, NAL_AUD = 1, 5, 6, 7, 8, 9


def nal_units(data: bytes) -> list[tuple[int, int]]:
    """(start, type) of each NAL unit of an Annex B byte string (start: the first byte after its start
    code; a 3- and a 4-byte start code are both found)."""
    out: list[tuple[int, int]] = []
    i, n = 0, len(data)
    while True:
        j = data.find(b"\x00\x00\x01", i)
        if j < 0 or j + 3 >= n:
            return out
        out.append((j + 3, data[j + 3] & 0x1F))
        i = j + 3


def is_keyframe(data: bytes) -> bool:
    """Whether an access unit holds an IDR slice (a decoder can start there, given SPS and PPS)."""
    return any(t == NAL_IDR for _s, t in nal_units(data))


def split_access_units(data: bytes) -> list[bytes]:
    """Cut Annex B bytes that may hold several whole access units into one bytes per unit. A unit
    starts at an AUD, SPS, PPS or SEI that follows a slice, or at a slice whose first_mb_in_slice is 0
    (its first payload bit set: ue(v) of 0) that follows a slice (H.264 7.4.1.2.3)."""
    nals = nal_units(data)
    if not nals:
        return [data] if data else []
    cuts = [0]
    seen_slice = False
    for start, t in nals:
        begins = False
        if t in (NAL_SLICE, NAL_IDR):
            first_mb_zero = start + 1 < len(data) and bool(data[start + 1] & 0x80)
            begins = seen_slice and first_mb_zero
            seen_slice = True
        elif t in (NAL_AUD, NAL_SPS, NAL_PPS, NAL_SEI):
            begins = seen_slice
            seen_slice = False if begins else seen_slice
        if begins:
            # back up over the start code (and a 4-byte start code's leading zero)
            cut = start - 3
            if cut > 0 and data[cut - 1] == 0:
                cut -= 1
            cuts.append(cut)
            if t in (NAL_SLICE, NAL_IDR):
                seen_slice = True
    cuts.append(len(data))
    return [data[a:b] for a, b in zip(cuts, cuts[1:], strict=False) if b > a]


@dataclass
class DecodedFrame:
    """One decoded picture: the FFmpeg frame (valid until the decoder's next call) and its unit's seq."""

    seq: int
    frame: Any  # av.VideoFrame

    @property
    def width(self) -> int:
        return int(self.frame.width)

    @property
    def height(self) -> int:
        return int(self.frame.height)

    def luma(self) -> U8:
        """The Y plane as an H × W uint8 image (a copy: the decoder reuses its buffers)."""
        plane = self.frame.planes[0]
        h, w = self.height, self.width
        rows = np.frombuffer(plane, np.uint8).reshape(h, plane.line_size)
        return np.array(rows[:, :w], dtype=np.uint8)

    def rgb(self) -> U8:
        """The picture as H × W × 3 RGB."""
        return np.asarray(self.frame.to_ndarray(format="rgb24"), dtype=np.uint8)


class H264Decoder:
    """Decodes one stream's access units in order (``seq`` increasing by one per unit)."""

    def __init__(self) -> None:
        import av  # PyAV: only the processes that decode load FFmpeg

        self._av = av
        self._ctx: Any = None
        self._last_seq: int | None = None
        self._synced = False
        self.reset()
        self.decoded = 0
        self.gaps = 0  # units missing between two that came
        self.errors = 0  # units FFmpeg refused
        self.waiting = 0  # units skipped while waiting for a key frame
        self.restarts = 0  # times seq went back: a new stream

    @property
    def synced(self) -> bool:
        return self._synced

    def decode(self, data: bytes, seq: int, keyframe: bool | None = None) -> DecodedFrame | None:
        """The picture of unit ``seq``, or None: before the first key frame, after a gap or an error
        until the next key frame, or when FFmpeg holds the picture back (it does not, for Tello-like
        streams without B frames). ``keyframe`` None: found from the unit's NAL types."""
        key = is_keyframe(data) if keyframe is None else keyframe
        if self._last_seq is not None and seq <= self._last_seq:
            log.info("h264 unit seq %d after %d: a new stream; decoding afresh from its key frame", seq, self._last_seq)
            self.restarts += 1
            self.reset()
        elif self._last_seq is not None and seq != self._last_seq + 1 and self._synced:
            self.gaps += seq - self._last_seq - 1
            self._synced = False
        self._last_seq = seq
        if not self._synced:
            if not key:
                self.waiting += 1
                return None
            self._synced = True
        try:
            frames = self._ctx.decode(self._av.Packet(data))
        except self._av.error.FFmpegError as exc:
            self.errors += 1
            self._synced = False
            log.debug("h264 unit %d did not decode: %s", seq, exc)
            return None
        if not frames:
            return None
        self.decoded += 1
        return DecodedFrame(seq, frames[-1])

    def reset(self) -> None:
        """Forget the stream (a new drone connection): wait for a key frame again."""
        self._ctx = self._av.CodecContext.create("h264", "r")
        self._ctx.thread_count = 1
        self._last_seq, self._synced = None, False


def decode_group(units: list[tuple[int, bytes]]) -> DecodedFrame | None:
    """The last picture of a group of units that starts at a key frame (drone_link's answer to "the
    latest frame": the units since the last key frame, decoded on request, not per frame)."""
    dec = H264Decoder()
    last: DecodedFrame | None = None
    for seq, data in units:
        last = dec.decode(data, seq) or last
    return last
