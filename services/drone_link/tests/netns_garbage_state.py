"""Runs INSIDE its own network namespace (see test_garbage.py): garbage to djitellopy's state port
(8890, fixed) from the drone's own address, through drone_link's port. Each datagram either parses as a
state or is counted once in ``LinkStats.bad_datagrams`` (also the ones that kill djitellopy's receiver
thread: it is started again), the warnings come once per kind, and a valid state after the garbage is
the port's latest. Garbage replies to a command, from the drone's address, likewise: counted, warned once,
the ``ok`` after them the command's answer."""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from resight_drone_link import tello_text
from resight_drone_link.port import DjiTelloPort

STATE_PORT = 8890  # djitellopy's, fixed: hence the namespace

pytestmark = pytest.mark.skipif(os.environ.get("RESIGHT_NETNS") != "1", reason="runs inside test_garbage.py's netns")


def state_datagram(bat: int, t: int = 0) -> bytes:
    return (
        "mid:-1;x:0;y:0;z:0;mpry:0,0,0;pitch:1;roll:-2;yaw:30;vgx:0;vgy:0;vgz:0;templ:60;temph:62;"
        f"tof:10;h:0;bat:{bat};baro:1.5;time:{t};agx:0;agy:0;agz:-1000;\r\n"
    ).encode("ascii")


def wait_for(predicate: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.002)
    return True


class Drone:
    """The drone's command port: each command is answered with the replies queued for it, then ``ok``."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.garbage: list[bytes] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                _text, client = self.sock.recvfrom(1024)
            except TimeoutError:
                continue
            for g in self.garbage:
                self.sock.sendto(g, client)
            self.sock.sendto(b"ok", client)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.sock.close()


@pytest.fixture(scope="module")
def drone() -> Iterator[Drone]:
    d = Drone()
    yield d
    d.close()


@pytest.fixture(scope="module")
def port(drone: Drone) -> Iterator[DjiTelloPort]:
    p = DjiTelloPort("0", "127.0.0.1", drone.sock.getsockname()[1])
    try:
        yield p
    finally:
        p.close()


VALID = state_datagram(50)
garbage = st.one_of(
    st.binary(max_size=300),
    st.integers(0, len(VALID) - 1).map(lambda n: VALID[:n]),  # truncated
    st.sampled_from([b"ok", b"error", b"", b"\xff\xfe", b";;;", b"bat:", b"a:b;c:d"]),
    st.tuples(
        st.sampled_from([b"bat:50", b"pitch:1", b"tof:10", b"agz:-1000"]),
        st.sampled_from([b"bat:nan", b"bat:200", b"pitch:inf", b"tof:x", b"agz:1e999", b"pitch:\xc3\xa9"]),
    ).map(lambda t: VALID.replace(t[0], t[1])),
)


def test_garbage_state_datagrams(port: DjiTelloPort, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.bind(("127.0.0.1", 0))
    probes = iter(range(1, 10**6))

    def alive() -> int:
        """Send valid states (a fresh flight time each) until the port has one: the receiver is up."""
        t = next(probes)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            tx.sendto(state_datagram(50, t), ("127.0.0.1", STATE_PORT))
            if wait_for(lambda: (st := port.latest_state()) is not None and st[0].flight_time_s == t, 0.05):
                return t
        raise AssertionError(f"no valid state reached the port after the garbage: {port.stats()}")

    alive()
    sent_bad = 0

    @settings(
        max_examples=40, deadline=None, database=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
    )
    @given(garbage)
    def run(g: bytes) -> None:
        nonlocal sent_bad
        bad0, st0 = port.stats().bad_datagrams, port.latest_state()
        tx.sendto(g, ("127.0.0.1", STATE_PORT))
        assert wait_for(lambda: port.stats().bad_datagrams > bad0 or port.latest_state() is not st0), repr(g)
        bad = port.stats().bad_datagrams - bad0
        if port.latest_state() is st0:
            assert bad == 1, (g, port.stats())  # counted once, also when it killed the receiver
            sent_bad += 1
        else:
            assert bad == 0  # it was a state after all (a truncation that kept every field)
        alive()  # and a valid state after it is the latest

    run()
    assert sent_bad >= 20 and port.stats().bad_datagrams == sent_bad
    assert port.stats().state_restarts >= 1  # non-ASCII ones killed djitellopy's receiver, started again
    mine = Counter(
        r.getMessage().split(":", 2)[1].strip()
        for r in caplog.records
        if r.name == "resight_drone_link.port" and "next ones only counted" in r.getMessage()
    )
    assert mine and all(n == 1 for n in mine.values()), mine
    theirs = Counter(r.getMessage().split(":", 1)[0] for r in caplog.records if r.name == "djitellopy")
    assert all(n == 1 for n in theirs.values()), theirs


def _no_answer(g: bytes) -> bool:
    """Whether ``g`` answers no control command (the port must skip and count it)."""
    try:
        text = tello_text.decode_reply(g)
    except tello_text.TelloParseError:
        return True
    return not (tello_text.is_ok(text) or tello_text.is_error(text))


def test_garbage_replies_to_commands(port: DjiTelloPort, drone: Drone, caplog: pytest.LogCaptureFixture) -> None:
    """Garbage from the drone's address before each answer (non-UTF-8, control bytes, text that answers
    nothing): each counted once in ``bad_replies``, warned once per kind, and the ``ok`` after it is the
    command's answer."""
    caplog.set_level(logging.WARNING, logger="resight_drone_link.port")

    @settings(
        max_examples=15, deadline=None, database=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
    )
    @given(st.lists(st.binary(min_size=1, max_size=40).filter(_no_answer), min_size=1, max_size=3))
    def run(garbage: list[bytes]) -> None:
        drone.garbage = garbage
        bad0 = port.stats().bad_replies
        reply = port.control("command", 3.0)
        assert reply.outcome == "ok", reply
        assert port.stats().bad_replies - bad0 == len(garbage)

    run()
    kinds = Counter(r.getMessage().split(":", 2)[1].strip() for r in caplog.records if "bad_replies" in r.getMessage())
    assert kinds and all(n == 1 for n in kinds.values()), kinds
