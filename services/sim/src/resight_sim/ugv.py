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
The pty's slave is linked at ``resight.paths.rover_serial_link(rover_id)``.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import select
import threading
import time
import tty
from pathlib import Path

from resight_sim.realtime import RealtimeRunner

log = logging.getLogger(__name__)


class UgvBase:
    def __init__(self, runner: RealtimeRunner, link: Path | None = None, feedback_hz: float = 20.0) -> None:
        self.runner = runner
        self.feedback_hz = feedback_hz
        self.feedback_sent = 0  # feedback lines written to the serial link
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.device = os.ttyname(self._slave)
        self.link = link
        self.garbage_lines = 0
        self.commands = 0
        self._buf = b""
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        if link is not None:
            link.parent.mkdir(parents=True, exist_ok=True)
            with contextlib.suppress(FileNotFoundError):
                link.unlink()
            link.symlink_to(self.device)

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
        if self.link is not None and self.link.is_symlink():
            with contextlib.suppress(OSError):
                self.link.unlink()
        for fd in (self.master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)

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
                r, _, _ = select.select([self.master], [], [], 0.05)
                if not r:
                    continue
                chunk = os.read(self.master, 4096)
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
                # never block the world on a reader that does not read: drop when the pty is full
                _, w, _ = select.select([], [self.master], [], 0)
                if w:
                    os.write(self.master, line)
                    self.feedback_sent += 1
            except OSError as exc:
                log.debug("UGV feedback write failed: %s", exc)
