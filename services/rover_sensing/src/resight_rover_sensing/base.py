"""The rover base behind ``RoverBasePort``: the Waveshare UGV JSON protocol over pyserial.

Out: ``{"T":1,"L":<m/s>,"R":<m/s>}`` (wheel speeds), ``{"T":0}`` (stop). In, ~20 Hz:
``{"T":1001,"L","R","odl","odr","r","p","y","v"}`` — wheel speeds m/s, odometers ``odl``/``odr``
in metres since the base started, IMU roll / pitch / yaw in degrees, battery volts. Vendor units
(degrees) are converted here, at the driver edge; everything past it is SI.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import serial

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BaseFeedback:
    stamp_ns: int
    left_mps: float
    right_mps: float
    left_distance_m: float
    right_distance_m: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    battery_v: float


class RoverBasePort(Protocol):
    def set_wheel_speeds(self, left_mps: float, right_mps: float) -> None: ...

    def stop(self) -> None: ...

    def latest(self) -> BaseFeedback | None: ...

    def wait_feedback(self, after_ns: int, timeout_s: float) -> BaseFeedback | None: ...

    def close(self) -> None: ...


# the largest magnitude of each feedback field a UGV can send: wheel speeds m/s, odometers m, IMU degrees, volts
FEEDBACK_LIMITS = {"L": 10.0, "R": 10.0, "odl": 1e7, "odr": 1e7, "r": 3600.0, "p": 3600.0, "y": 3600.0, "v": 1000.0}


def _finite(v: object) -> bool:
    """A JSON number (not a bool) that is a finite float: ``10**400`` is an int no float holds."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


def parse_feedback(line: bytes, stamp_ns: int) -> BaseFeedback | None:
    """A T=1001 feedback line, or None for the base's other messages; ValueError for anything else
    (not JSON, not a message with a numeric ``T``, malformed feedback)."""
    try:
        msg = json.loads(line)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, UnicodeDecodeError; "[[[[…" nested too deep
        raise ValueError(f"not JSON: {line[:60]!r} ({type(exc).__name__}: {str(exc)[:60]})") from None
    if not isinstance(msg, dict) or not _finite(msg.get("T")):
        raise ValueError(f"not a UGV message (a JSON object with a numeric T): {line[:60]!r}")
    if msg["T"] != 1001:
        return None
    vals = {}
    for k, limit in FEEDBACK_LIMITS.items():
        v = msg.get(k)
        if not _finite(v):
            raise ValueError(f"feedback field {k!r} missing or not a finite number: {str(v)[:30]}")
        vals[k] = float(v)  # type: ignore[arg-type]
        if abs(vals[k]) > limit:  # a finite 1e300 odometer would make the odometry's pose infinite
            raise ValueError(f"feedback field {k!r} = {vals[k]:g} beyond any UGV's (|{k}| <= {limit:g})")
    return BaseFeedback(
        stamp_ns,
        vals["L"],
        vals["R"],
        vals["odl"],
        vals["odr"],
        math.radians(vals["r"]),
        math.radians(vals["p"]),
        math.radians(vals["y"]),
        vals["v"],
    )


class UgvSerialBase:
    """``RoverBasePort`` over a serial port: any pyserial URL — a device (a real UGV's UART,
    ``/dev/ttyUSB0``, or the simulator's pty link), ``socket://host:port`` (the simulator's TCP line,
    a ser2net), ``rfc2217://host:port``. A line that fails (the peer restarted, the cable was
    replugged) is reopened until it answers again."""

    def __init__(self, port: str | Path, baudrate: int = 115200, max_wheel_mps: float = 0.8) -> None:
        self.port = str(port)
        self.max_wheel_mps = max_wheel_mps
        self._ser = serial.serial_for_url(self.port, baudrate=baudrate, timeout=0.1, write_timeout=0.5)
        self.reopened = 0  # times the line failed and was opened again
        self._cond = threading.Condition()
        self._latest: BaseFeedback | None = None
        # every feedback line of the last few seconds, in order: a reader that wakes late still gets
        # each one (the odometry integrates them all), not only the newest
        self._recent: deque[BaseFeedback] = deque(maxlen=256)
        self.bad_lines = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read_loop, name="ugv-serial", daemon=True)
        self._thread.start()

    def _write(self, obj: dict[str, float | int]) -> None:
        self._ser.write((json.dumps(obj, separators=(",", ":")) + "\n").encode())

    def set_wheel_speeds(self, left_mps: float, right_mps: float) -> None:
        if not (math.isfinite(left_mps) and math.isfinite(right_mps)):
            raise ValueError(f"wheel speeds must be finite, got L={left_mps!r} R={right_mps!r}")
        m = self.max_wheel_mps
        self._write({"T": 1, "L": round(max(-m, min(m, left_mps)), 4), "R": round(max(-m, min(m, right_mps)), 4)})

    def stop(self) -> None:
        self._write({"T": 0})

    def latest(self) -> BaseFeedback | None:
        with self._cond:
            return self._latest

    def wait_feedback(self, after_ns: int, timeout_s: float) -> BaseFeedback | None:
        """The first feedback stamped after ``after_ns`` (None on timeout): every line in turn, so a
        caller that asks again with the stamp it got misses none."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._latest is None or self._latest.stamp_ns <= after_ns:
                left = deadline - time.monotonic()
                if left <= 0 or self._stop.is_set():
                    return None
                self._cond.wait(left)
            return next(fb for fb in self._recent if fb.stamp_ns > after_ns)

    def _read_loop(self) -> None:
        buf = b""
        while not self._stop.is_set():
            try:
                # what has arrived (at least one byte, or nothing after the timeout): a fixed
                # read(4096) waits out the 0.1 s timeout and hands over two 20 Hz lines at once
                chunk = self._ser.read(max(1, self._ser.in_waiting))
            except (serial.SerialException, OSError) as exc:
                if not self._stop.is_set():
                    self._reopen(exc)
                buf = b""
                continue
            if not chunk:
                continue
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                line = line.strip()
                if not line:
                    continue
                try:
                    fb = parse_feedback(line, time.time_ns())
                except ValueError as exc:
                    self._bad_line(str(exc))
                    continue
                if fb is not None:
                    with self._cond:
                        if self._latest is not None and fb.stamp_ns <= self._latest.stamp_ns:
                            fb = dataclasses.replace(fb, stamp_ns=self._latest.stamp_ns + 1)  # strictly increasing
                        self._latest = fb
                        self._recent.append(fb)
                        self._cond.notify_all()
            if len(buf) > 65536:
                self._bad_line(f"{len(buf)} bytes without a line end: {buf[:30]!r}")
                buf = b""

    def _bad_line(self, why: str) -> None:
        """Count a line that is no UGV message (``bad_lines``); only the first is warned about."""
        self.bad_lines += 1
        if self.bad_lines == 1:
            log.warning("rover base sent a malformed line (further ones only counted in bad_lines): %s", why)

    def _reopen(self, exc: BaseException) -> None:
        """Open the failed line again, every 0.5 s until it opens or the driver closes."""
        log.warning("rover base serial line %s failed (%s); reopening it", self.port, exc)
        while not self._stop.wait(0.5):
            try:
                self._ser.close()
                self._ser.open()
            except (serial.SerialException, OSError) as again:
                log.debug("rover base serial line %s still closed: %s", self.port, again)
                continue
            self.reopened += 1
            log.info("rover base serial line %s open again", self.port)
            return

    def close(self) -> None:
        self._stop.set()
        try:
            self.stop()
        except (serial.SerialException, OSError) as exc:
            log.debug("stop on close failed: %s", exc)
        self._thread.join(timeout=1.0)
        self._ser.close()
