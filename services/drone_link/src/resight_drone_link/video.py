"""The Tello's video as it arrives: H.264 (Annex B) on a UDP port, each access unit cut into 1460-byte
datagrams (the last one shorter). :class:`H264Receiver` puts the units back together and hands each on
undecoded, in order, stamped with its arrival time. Nothing here decodes a picture: the consumers do,
once, into what each needs (``resight.video``).

Why not djitellopy's frame reader: it decodes every frame into a PIL RGB image (8.5 ms a 960 × 720
frame here, a quarter of a core at 30 fps) that drone_link then had to JPEG-encode (5.7 ms more) for
consumers that turned it into grey again; and it opens the stream with FFmpeg's probe under a 5 s
timeout that, on a loaded machine, left the reader dead while the open succeeded. djitellopy still
drives the drone (``streamon``, the ports); only its decoder is not used.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from resight import video

log = logging.getLogger(__name__)

DATAGRAM_BYTES = 1460  # the Tello's video datagram size: a shorter one ends an access unit
MAX_UNIT_BYTES = 2_000_000  # a unit this big without a short datagram is not a Tello stream
START_CODES = (b"\x00\x00\x01", b"\x00\x00\x00\x01")  # Annex B


@dataclass(frozen=True)
class AccessUnit:
    seq: int  # 1, 2, … in arrival order over the receiver's life (a gap: a unit dropped here)
    data: bytes  # Annex B
    keyframe: bool
    stamp_ns: int  # wall-clock arrival of its last datagram


@dataclass
class ReceiverStats:
    datagrams: int = 0
    units: int = 0
    keyframes: int = 0
    foreign_datagrams: int = 0  # from another address than the drone's
    oversized: int = 0  # bytes thrown away: no unit end within MAX_UNIT_BYTES
    garbage: int = 0  # datagram runs (up to a short one) from the drone that are not H.264: no start code first
    last_unit_monotonic: float = 0.0


class H264Receiver:
    """Receives one drone's video on ``0.0.0.0:port`` (as djitellopy's reader binds it) from
    ``host`` only, and calls ``on_unit`` for each access unit on its own thread."""

    def __init__(
        self,
        drone_id: str,
        host: str,
        port: int,
        on_unit: Callable[[AccessUnit], None],
        *,
        bind_host: str = "0.0.0.0",  # noqa: S104 (the drone sends to the client's port; see docstring)
        datagram_bytes: int = DATAGRAM_BYTES,
    ) -> None:
        self.drone_id, self.host, self.port = drone_id, host, int(port)
        self._on_unit = on_unit
        self._datagram_bytes = datagram_bytes
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # no SO_REUSEADDR: a second receiver on the port (another drone configured with the same
        # video_port) must fail here, not share the datagrams
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
        try:
            self._sock.bind((bind_host, self.port))
        except OSError as exc:
            self._sock.close()
            raise OSError(f"drone {drone_id}: cannot receive video on {bind_host}:{self.port}: {exc}") from exc
        self._sock.settimeout(0.25)
        self.stats = ReceiverStats()
        self._seq = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"tello-video-{drone_id}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        buf = bytearray()
        while not self._stop.is_set():
            try:
                data, (src, _port) = self._sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError as exc:
                if not self._stop.is_set():
                    log.error("drone %s: video socket failed, no more video: %s", self.drone_id, exc)
                return
            if src != self.host:
                self.stats.foreign_datagrams += 1
                continue
            self.stats.datagrams += 1
            buf += data
            if len(data) >= self._datagram_bytes:
                if len(buf) > MAX_UNIT_BYTES:
                    self.stats.oversized += len(buf)
                    log.warning("drone %s: %d video bytes without a unit end; dropped", self.drone_id, len(buf))
                    buf.clear()
                continue
            stamp = time.time_ns()
            data = bytes(buf)
            buf.clear()
            if not data.startswith(START_CODES):  # every unit the drone sends begins with one
                self.stats.garbage += 1
                if self.stats.garbage == 1:
                    log.warning(
                        "drone %s: %d video bytes that are not H.264 (no start code first: %r); dropped, "
                        "the next ones only counted (video.garbage)",
                        self.drone_id,
                        len(data),
                        data[:8],
                    )
                continue
            for unit in video.split_access_units(data):
                self._emit(unit, stamp)

    def _emit(self, data: bytes, stamp_ns: int) -> None:
        self._seq += 1
        key = video.is_keyframe(data)
        self.stats.units += 1
        self.stats.keyframes += int(key)
        self.stats.last_unit_monotonic = time.monotonic()
        try:
            self._on_unit(AccessUnit(self._seq, data, key, stamp_ns))
        except Exception:  # the receiver outlives a consumer's fault
            log.exception("drone %s: video unit %d: consumer failed", self.drone_id, self._seq)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sock.close()
