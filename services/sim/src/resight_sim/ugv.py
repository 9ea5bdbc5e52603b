"""The rover's base on a pseudo-terminal, speaking the Waveshare UGV JSON protocol.

In (one JSON object per line):
  ``{"T":1,"L":<m/s>,"R":<m/s>}``   wheel speeds (clamped to the base's limit)
  ``{"T":13,"X":<m/s>,"Z":<rad/s>}`` linear / angular speed
  ``{"T":0}``                        stop
A speed that is not renewed within 1 s stops the base. Anything else (not JSON, not an object,
unknown ``T``, missing or non-numeric fields) is counted in ``garbage_lines`` and ignored.

Out, at 20 Hz: ``{"T":1001,"L":…,"R":…,"odl":…,"odr":…,"r":…,"p":…,"y":…,"v":…}`` — wheel speeds
in m/s, odometers ``odl``/``odr`` in **metres** since the base started (encoder-measured, so they
carry the odometry drift), roll / pitch / yaw of the base's IMU in degrees, battery in volts.
The line is a pseudo-terminal (``PtyLink``: its slave linked at
``resight.paths.rover_serial_link(rover_id)``, for a driver on the same machine) or a TCP port
(``TcpLink``: what pyserial's ``socket://host:port`` opens, so the driver may be in another
container or on another host).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import select
import socket
import threading
import time
import tty
from pathlib import Path
from typing import Protocol

from resight_sim.realtime import RealtimeRunner

log = logging.getLogger(__name__)


class SerialLink(Protocol):
    """The base's end of its serial line: bytes in and out, never blocking the world."""

    name: str  # what a driver opens: a device path or a socket:// URL

    def read(self, timeout_s: float) -> bytes:
        """What has arrived within ``timeout_s`` (b"" for nothing)."""
        ...

    def send(self, data: bytes) -> bool:
        """Write ``data`` whole, or drop it (False) when nobody reads or the reader does not keep up."""
        ...

    def close(self) -> None: ...


class PtyLink:
    """A pseudo-terminal: the base holds the master, a serial driver opens the slave (``name``),
    linked at ``link`` when given."""

    def __init__(self, link: Path | None = None) -> None:
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.name = os.ttyname(self._slave)
        self.link = link
        if link is not None:
            link.parent.mkdir(parents=True, exist_ok=True)
            with contextlib.suppress(FileNotFoundError):
                link.unlink()
            link.symlink_to(self.name)

    def read(self, timeout_s: float) -> bytes:
        r, _, _ = select.select([self.master], [], [], timeout_s)
        return os.read(self.master, 4096) if r else b""

    def send(self, data: bytes) -> bool:
        # drop when the pty is full (nobody reads the slave)
        _, w, _ = select.select([], [self.master], [], 0)
        if not w:
            return False
        os.write(self.master, data)
        return True

    def close(self) -> None:
        if self.link is not None and self.link.is_symlink():
            with contextlib.suppress(OSError):
                self.link.unlink()
        for fd in (self.master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)


class TcpLink:
    """The serial line as a TCP port, one connection at a time (a serial cable has two ends): a new
    connection replaces the one before, as a cable plugged into another computer would. ``port`` 0
    takes a free one; ``name`` is the ``socket://`` URL a driver opens."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self._listener = socket.create_server((host, port))
        self.host, self.port = self._listener.getsockname()[:2]
        self.name = f"socket://{self.host}:{self.port}"
        self._client: socket.socket | None = None
        self._lock = threading.Lock()  # the client, between the reader (which replaces it) and send
        self.connections = 0

    def read(self, timeout_s: float) -> bytes:
        with self._lock:
            client = self._client
        watch = [self._listener] + ([client] if client is not None else [])
        r, _, _ = select.select(watch, [], [], timeout_s)
        if self._listener in r:
            conn, peer = self._listener.accept()
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(1.0)
            with self._lock:
                old, self._client = self._client, conn
                self.connections += 1
            if old is not None:
                old.close()
                log.info("UGV base: %s:%s took the serial line over from the previous connection", *peer[:2])
            return b""
        if client is None or client not in r:
            return b""
        try:
            data = client.recv(4096)
        except OSError:
            data = b""
        if not data:  # the driver hung up: wait for the next one
            self._drop(client)
        return data

    def _drop(self, client: socket.socket) -> None:
        with self._lock:
            if self._client is client:
                self._client = None
        client.close()

    def send(self, data: bytes) -> bool:
        with self._lock:
            client = self._client
            if client is None:
                return False
            try:
                _, w, _ = select.select([], [client], [], 0)
                if not w:
                    return False
                client.sendall(data)  # writable: a line fits in the socket's buffer
            except OSError:
                return False
            return True

    def close(self) -> None:
        with self._lock:
            client, self._client = self._client, None
        if client is not None:
            client.close()
        self._listener.close()


class UgvBase:
    """The simulated base on a serial line: a pty linked at ``link`` (the default), or ``serial``
    given (a ``TcpLink``, say) that line instead."""

    def __init__(
        self,
        runner: RealtimeRunner,
        link: Path | None = None,
        feedback_hz: float = 20.0,
        serial: SerialLink | None = None,
    ) -> None:
        self.runner = runner
        self.feedback_hz = feedback_hz
        self.feedback_sent = 0  # feedback lines written to the serial link
        self.serial: SerialLink = serial if serial is not None else PtyLink(link)
        self.device = self.serial.name
        self.link = link if serial is None else None
        self.garbage_lines = 0
        self.commands = 0
        self._buf = b""
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    def start(self) -> None:
        for name, fn in (("ugv-read", self._read_loop), ("ugv-feedback", self._feedback_loop)):
            t = threading.Thread(target=fn, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        log.info("UGV base on %s%s", self.device, f" (linked at {self.link})" if self.link else "")

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=3.0)
        self.serial.close()

    # --- input ------------------------------------------------------------------------------
    def handle_line(self, line: bytes) -> bool:
        """Apply one line; False (and counted) when it is garbage."""
        try:
            msg = json.loads(line.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError):
            msg = None
        ok = isinstance(msg, dict) and self._apply(msg)
        if not ok:
            self.garbage_lines += 1
            if self.garbage_lines == 1 or self.garbage_lines % 100 == 0:
                log.warning("UGV base: ignored %d garbage line(s), last %r", self.garbage_lines, line[:80])
        return ok

    @staticmethod
    def _num(msg: dict[str, object], key: str) -> float | None:
        v = msg.get(key)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            return None
        return float(v)

    def _apply(self, msg: dict[str, object]) -> bool:
        t = msg.get("T")
        # the rover is looked up under the lock on every command: a reset may have replaced the world
        if t == 1:
            left, right = self._num(msg, "L"), self._num(msg, "R")
            if left is None or right is None:
                return False
            with self.runner.lock:
                self.runner.sim.rover.set_wheel_speeds(left, right)
        elif t == 13:
            x, z = self._num(msg, "X"), self._num(msg, "Z")
            if x is None or z is None:
                return False
            with self.runner.lock:
                self.runner.sim.rover.set_twist(x, z)
        elif t == 0:
            with self.runner.lock:
                self.runner.sim.rover.set_wheel_speeds(0.0, 0.0)
        else:
            return False
        self.commands += 1
        return True

    def _read_loop(self) -> None:
        while not self._stop.is_set():
            try:
                chunk = self.serial.read(0.05)
                if not chunk:
                    continue
            except OSError:
                if self._stop.is_set():
                    return
                time.sleep(0.05)
                continue
            self._buf += chunk
            while b"\n" in self._buf:
                line, self._buf = self._buf.split(b"\n", 1)
                line = line.strip(b"\r ")
                if line:
                    self.handle_line(line)
            if len(self._buf) > 4096:  # a line that never ends is garbage too
                self._buf = b""
                self.garbage_lines += 1

    # --- output -----------------------------------------------------------------------------
    def feedback(self) -> dict[str, float | int]:
        with self.runner.lock:
            rv = self.runner.sim.rover
            r, p, y = rv.imu_rpy_deg()
            return {
                "T": 1001,
                "L": round(rv.v_left, 4),
                "R": round(rv.v_right, 4),
                "odl": round(rv.odometer_left_m, 5),
                "odr": round(rv.odometer_right_m, 5),
                "r": round(r, 2),
                "p": round(p, 2),
                "y": round(y, 2),
                "v": round(rv.battery_v, 2),
            }

    def _feedback_loop(self) -> None:
        period = 1.0 / self.feedback_hz
        while not self._stop.wait(period):
            line = (json.dumps(self.feedback(), separators=(",", ":")) + "\n").encode()
            try:
                # never block the world on a reader that does not read: the link drops the line
                if self.serial.send(line):
                    self.feedback_sent += 1
            except OSError as exc:
                log.debug("UGV feedback write failed: %s", exc)
