"""drone_link's H.264 receiver on loopback: access units put back together from the Tello's 1460-byte
datagrams — also a unit that is an exact multiple of 1460 bytes (no short datagram ends it) — and a
second receiver on the same port refused by name."""

from __future__ import annotations

import socket
import threading

import numpy as np
import pytest
from resight.testing.h264 import H264Stream
from resight_drone_link.video import DATAGRAM_BYTES, AccessUnit, H264Receiver


def _units(n: int) -> list[bytes]:
    enc = H264Stream(160, 120, gop=4)
    rng = np.random.default_rng(2)
    return [enc.encode(rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)) for _ in range(n)]


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_units_come_back_whole_in_order_even_an_exact_multiple_of_the_datagram_size() -> None:
    units = _units(8)
    # unit 3 padded with a filler NAL (type 12) to a whole number of datagrams: nothing short ends it
    k = -(-(len(units[3]) + 5) // DATAGRAM_BYTES)
    pad = k * DATAGRAM_BYTES - len(units[3]) - 5
    units[3] = units[3] + b"\x00\x00\x01\x0c" + b"\xff" * pad + b"\x80"
    assert len(units[3]) % DATAGRAM_BYTES == 0
    got: list[AccessUnit] = []
    done = threading.Event()

    def on_unit(u: AccessUnit) -> None:
        got.append(u)
        if len(got) == len(units):
            done.set()

    port = _free_port()
    rx = H264Receiver("0", "127.0.0.1", port, on_unit, bind_host="127.0.0.1")
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for u in units:
                for i in range(0, len(u), DATAGRAM_BYTES):
                    tx.sendto(u[i : i + DATAGRAM_BYTES], ("127.0.0.1", port))
        assert done.wait(5.0), f"{len(got)} units of {len(units)}"
        assert [u.data for u in got] == units
        assert [u.seq for u in got] == list(range(1, len(units) + 1))
        assert [u.keyframe for u in got] == [i % 4 == 0 for i in range(len(units))]
        assert got[3].stamp_ns == got[4].stamp_ns  # unit 3 ended only when unit 4's short datagram came
        with pytest.raises(OSError, match=f"cannot receive video on 127.0.0.1:{port}"):
            H264Receiver("1", "127.0.0.1", port, on_unit, bind_host="127.0.0.1")
    finally:
        rx.close()
