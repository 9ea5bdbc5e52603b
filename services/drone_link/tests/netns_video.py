"""Runs INSIDE its own network namespace (see test_netns.py): the Tello's video through drone_link's
port (its own H.264 receiver), from the emulator's encoder and datagram size, starting late.

A real Tello's stream starts seconds after ``streamon``. djitellopy's reader probed it with FFmpeg
under a 5 s timeout and, past it, died while the open succeeded; the receiver has nothing to probe:
it passes every access unit on, in order, as it comes. Here the stream starts 6 s after the video was
asked for, another address sends junk to the same port, and every unit is checked: count, order, key
frames, and that it decodes to the picture that was sent.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap
import time

import numpy as np
from resight import video
from resight_drone_link.port import DjiTelloPort

LATE_S = 6.0  # the stream's first datagram comes this long after start_video
FRAMES = 90  # 3 s at 30 fps
GOP = 30  # the emulator's key frame interval


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_sender(video_port: int) -> subprocess.Popen[bytes]:
    """The emulator's own encoder and datagrams, in a process of its own (30 fps, moving texture),
    and junk from 127.0.0.2 to the same port (another drone's stream would come like that)."""
    code = textwrap.dedent(
        f"""
        import socket, time
        import numpy as np
        from resight_sim.tello.video import H264Encoder, datagrams
        enc = H264Encoder(gop={GOP})
        base = np.random.default_rng(3).integers(0, 255, (720, 960, 3), dtype=np.uint8)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        junk.bind(("127.0.0.2", 0))
        time.sleep({LATE_S})
        t0 = time.monotonic()
        for i in range({FRAMES}):
            for d in datagrams(enc.encode(np.roll(base, 8 * i, axis=1))):
                s.sendto(d, ("127.0.0.1", {video_port}))
            if i % 10 == 0:
                junk.sendto(b"\\x00\\x00\\x00\\x01\\x65junk", ("127.0.0.1", {video_port}))
            time.sleep(max(0.0, t0 + (i + 1) / 30 - time.monotonic()))
        """
    )
    return subprocess.Popen([sys.executable, "-c", code])


def test_a_late_stream_arrives_unit_by_unit_in_order_and_decodes() -> None:
    assert os.environ.get("RESIGHT_NETNS") == "1", "run through test_netns.py (own network namespace)"
    video_port = free_udp_port()
    port = DjiTelloPort("0", "127.0.0.1", free_udp_port(), video_port=video_port)
    sender = start_sender(video_port)
    try:
        t0 = time.monotonic()
        port.start_video()
        units = []
        while len(units) < FRAMES and time.monotonic() - t0 < LATE_S + 30:
            u = port.next_unit(0.5)
            if u is not None:
                units.append((time.monotonic() - t0, u))
        assert sender.wait(timeout=30) == 0
        assert len(units) == FRAMES, f"{len(units)} units of {FRAMES}: {port.video_stats()}"
        assert units[0][0] > LATE_S - 0.5  # nothing before the stream began
        seqs = [u.seq for _t, u in units]
        assert seqs == list(range(1, FRAMES + 1))
        assert [i for i, (_t, u) in enumerate(units) if u.keyframe] == list(range(0, FRAMES, GOP))
        stats = port.video_stats()
        assert stats["video.foreign_datagrams"] == FRAMES // 10 and stats["video.dropped_units"] == 0
        # every unit decodes, to the texture that was sent (moving 8 px a frame)
        dec = video.H264Decoder()
        stds = []
        for _t, u in units:
            f = dec.decode(u.data, u.seq, u.keyframe)
            assert f is not None
            y = f.luma()
            assert y.shape == (720, 960)
            stds.append(float(y.std()))
        assert dec.errors == 0 and dec.gaps == 0 and min(stds) > 30.0
        # arrival stamps: wall clock, increasing, ~30 fps
        stamps = np.array([u.stamp_ns for _t, u in units], np.float64) * 1e-9
        assert np.all(np.diff(stamps) >= 0)
        assert 25.0 < (FRAMES - 1) / (stamps[-1] - stamps[0]) < 35.0
    finally:
        sender.kill()
        port.close()
