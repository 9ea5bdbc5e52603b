"""resight.testing.proxy: bytes through intact and counted per direction, latency and the bandwidth cap
as lower bounds (nothing can arrive sooner), cuts hold and then deliver in order, resets close."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
from resight.testing.proxy import LinkProxy


class Echo:
    """A loopback TCP server that sends back what it receives."""

    def __init__(self) -> None:
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = int(self.server.getsockname()[1])
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.server.accept()
            except OSError:
                return
            threading.Thread(target=self._echo, args=(conn,), daemon=True).start()

    @staticmethod
    def _echo(conn: socket.socket) -> None:
        with conn:
            while data := conn.recv(65536):
                conn.sendall(data)


@pytest.fixture
def link() -> Iterator[LinkProxy]:
    echo = Echo()
    proxy = LinkProxy(("127.0.0.1", 0), ("127.0.0.1", echo.port)).start()
    yield proxy
    proxy.stop()
    echo.server.close()


def _recv_exactly(s: socket.socket, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        chunk = s.recv(n - len(buf))
        assert chunk, f"connection ended after {len(buf)} of {n} bytes"
        buf += chunk
    return bytes(buf)


def _wait_counters(link: LinkProxy, up: int, down: int) -> None:
    deadline = time.monotonic() + 5.0
    while (c := link.counters()).up_bytes < up or c.down_bytes < down:
        assert time.monotonic() < deadline, c
        time.sleep(0.01)


def test_bytes_arrive_intact_and_are_counted_each_way(link: LinkProxy) -> None:
    payload = np.random.default_rng(0).integers(0, 256, 3_000_001, dtype=np.uint8).tobytes()
    with socket.create_connection(link.address) as s:
        sender = threading.Thread(target=s.sendall, args=(payload,))
        sender.start()
        back = _recv_exactly(s, len(payload))
        sender.join()
    assert back == payload
    _wait_counters(link, len(payload), len(payload))
    c = link.counters()
    assert (c.up_bytes, c.down_bytes, c.connections) == (len(payload), len(payload), 1)


def test_latency_each_way_is_a_lower_bound_on_the_round_trip(link: LinkProxy) -> None:
    link.set_latency(0.040, 0.060)
    with socket.create_connection(link.address) as s:
        for _ in range(3):
            t0 = time.monotonic()
            s.sendall(b"ping")
            assert _recv_exactly(s, 4) == b"ping"
            assert time.monotonic() - t0 >= 0.100


def test_bandwidth_cap_is_a_lower_bound_on_the_transfer_time(link: LinkProxy) -> None:
    link.set_bandwidth(200_000.0, None)  # up capped, down free
    link.down.bandwidth_Bps = None
    n = 100_000
    with socket.create_connection(link.address) as s:
        t0 = time.monotonic()
        s.sendall(b"x" * n)
        _recv_exactly(s, n)
        elapsed = time.monotonic() - t0
    burst = link.up.burst_bytes
    assert elapsed >= (n - burst) / 200_000.0


def test_a_cut_holds_the_bytes_and_delivers_them_in_order_on_restore(link: LinkProxy) -> None:
    with socket.create_connection(link.address) as s:
        s.sendall(b"before")
        assert _recv_exactly(s, 6) == b"before"
        link.cut(True)
        s.sendall(b"during-1")
        s.sendall(b"during-2")
        s.settimeout(0.3)
        with pytest.raises(TimeoutError):
            s.recv(1)
        assert link.counters().up_bytes == 6
        link.cut(False)
        s.settimeout(5.0)
        assert _recv_exactly(s, 16) == b"during-1during-2"


def test_reset_closes_the_connection_and_new_ones_are_accepted(link: LinkProxy) -> None:
    with socket.create_connection(link.address) as s:
        s.sendall(b"a")
        assert _recv_exactly(s, 1) == b"a"
        link.reset()
        s.settimeout(5.0)
        try:
            end = s.recv(1)
        except ConnectionResetError:
            end = b""
        assert end == b""
    assert link.open_connections() == 0
    with socket.create_connection(link.address) as s2:
        s2.sendall(b"b")
        assert _recv_exactly(s2, 1) == b"b"
    assert link.counters().connections == 2
