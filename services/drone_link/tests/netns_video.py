"""Runs INSIDE its own network namespace (see test_netns.py): djitellopy's video reader, through
drone_link's port, against an H.264 stream that starts late.

A real Tello's stream starts seconds after ``streamon``, and on a loaded machine FFmpeg probes a
960 x 720 stream for longer than djitellopy's 5 s open timeout. That timeout is also the one FFmpeg's
UDP reader thread obeys: past it the thread stops for good and decoding dies a few frames later
("Immediate exit requested"), each reopen costing another probe. Here the stream starts 6 s after the
video was asked for — past the 5 s — deterministically, without depending on the machine's load.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap
import time

from resight_drone_link.port import DjiTelloPort

LATE_S = 6.0  # the stream's first datagram comes this long after start_video
SEND_S = 8.0


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_sender(video_port: int) -> subprocess.Popen[bytes]:
    """The emulator's own encoder and datagram size, in a process of its own (30 fps, moving texture)."""
    code = textwrap.dedent(
        f"""
        import socket, time
        import numpy as np
        from resight_sim.tello.video import H264Encoder, datagrams
        enc = H264Encoder()
        base = np.random.default_rng(3).integers(0, 255, (720, 960, 3), dtype=np.uint8)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        time.sleep({LATE_S})
        t0, i = time.monotonic(), 0
        while time.monotonic() - t0 < {SEND_S}:
            for d in datagrams(enc.encode(np.roll(base, 8 * i, axis=1))):
                s.sendto(d, ("127.0.0.1", {video_port}))
            i += 1
            time.sleep(max(0.0, t0 + i / 30 - time.monotonic()))
        """
    )
    return subprocess.Popen([sys.executable, "-c", code])


def test_a_late_stream_opens_once_and_keeps_decoding() -> None:
    assert os.environ.get("RESIGHT_NETNS") == "1", "run through test_netns.py (own network namespace)"
    video_port = free_udp_port()
    port = DjiTelloPort("0", "127.0.0.1", free_udp_port(), video_port=video_port)
    sender = start_sender(video_port)
    try:
        t0 = time.monotonic()
        port.start_video()
        while port.latest_frame() is None and time.monotonic() - t0 < LATE_S + SEND_S:
            time.sleep(0.01)
        first = port.latest_frame()
        assert first is not None, f"no frame decoded: {port.stats()}"
        t_first = time.monotonic() - t0
        assert t_first > LATE_S - 0.5  # nothing before the stream began
        # the decoder keeps going: frames keep coming for as long as the stream runs
        seqs, t_end = [first[0]], t0 + LATE_S + SEND_S - 0.5
        while time.monotonic() < t_end:
            time.sleep(0.25)
            f = port.latest_frame()
            assert f is not None
            seqs.append(f[0])
        stalls = sum(1 for a, b in zip(seqs, seqs[1:], strict=False) if b == a)
        assert stalls <= 2, f"decoding stalled: {seqs} ({port.stats()})"
        assert seqs[-1] - seqs[0] > 30, seqs
        # one open: neither a failed open (5 s timeout) nor a dead decoder was counted
        assert port.stats().video_restarts == 0, port.stats()
        frame = port.latest_frame()
        assert frame is not None and frame[1].shape == (720, 960, 3) and float(frame[1].std()) > 30.0
    finally:
        sender.kill()
        port.close()
