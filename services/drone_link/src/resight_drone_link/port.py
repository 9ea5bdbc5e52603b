"""The drone behind an interface: :class:`TelloPort` and its one implementation on djitellopy 2.5.0.

djitellopy is used unmodified (its sockets and receiver threads), composed so that none of its known
faults reaches the rest of the system; the video is received by :class:`~resight_drone_link.video.H264Receiver`
instead of djitellopy's frame reader (why: that module's docstring):

- **Replies matched by order only.** Every exchange drains the reply buffer first, sends once, and
  accepts only a reply of the expected shape (``ok``/``error…`` for a control command, a parsable
  number for a read); anything else (a stray ``ok`` from ``emergency``, a late answer to a timed-out
  command, non-UTF-8 garbage) is counted as a bad reply and skipped. After a timeout the next exchange
  waits a short grace period and drains again (resync).
- **Slow moves re-sent after 7 s.** We never call ``send_control_command`` (which retries); a control
  command is sent exactly once with a timeout sized to the motion. A move is never flown twice.
- **Read helpers crash on real formats.** Reads go through our own parsers (``tello_text``).
- **The state thread dies on one non-ASCII datagram.** A watcher notices when no thread runs
  djitellopy's ``udp_state_receiver`` any more and starts it again (in a loop that restarts it after
  every fault). Each received state dict is converted by our own parser; a bad one is counted and
  skipped. State older than ``stale_after_s`` is reported stale.
- **connect() waits 1 s for state.** We send ``command`` ourselves and wait as long as configured.
- **Ints where floats are passed (TypeError).** We format the SDK text ourselves.
- **Black placeholder frame, late first frames, a reader dead after a slow probe.** Not djitellopy's
  decoder: H.264 access units are passed on as received, in order (:meth:`TelloPort.next_unit`).
- **~21 s hang in __del__ while "flying".** ``close()`` clears djitellopy's flags before ``end()``.
"""

from __future__ import annotations

import ipaddress
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from resight_drone_link import tello_text
from resight_drone_link.tello_text import StateSample, TelloParseError
from resight_drone_link.video import AccessUnit, H264Receiver

log = logging.getLogger(__name__)

EMULATOR_HOST = "127.0.0.1"
EMULATOR_PORT = 9889
STATE_RECEIVER_NAME = "udp_state_receiver"
MIN_COMMAND_GAP_S = 0.1  # the Tello drops commands sent closer together


@dataclass(frozen=True)
class Reply:
    """The end of one exchange: ``outcome`` is "ok", "error" (the drone's text), "timeout" or
    "interrupted" (``emergency`` was sent while it waited)."""

    outcome: str
    text: str
    sent: str
    duration_s: float


@dataclass
class LinkStats:
    bad_datagrams: int = 0
    bad_replies: int = 0
    state_restarts: int = 0
    video_restarts: int = 0
    last_error: str = ""


class TelloPort(Protocol):
    """One drone, SI units. Implementations never raise for what the drone says; they report it."""

    drone_id: str

    def connect(self, state_timeout_s: float = 5.0) -> Reply: ...

    def control(self, text: str, timeout_s: float) -> Reply:
        """Send one SDK control command once and wait up to ``timeout_s`` for ``ok``/``error``."""
        ...

    def send_no_reply(self, text: str) -> None:
        """Send without waiting (``emergency``, ``rc``); any reply that comes is drained later."""
        ...

    def read(self, text: str, parse: Callable[[str], float], timeout_s: float = 3.0) -> float | None:
        """A read command (``battery?``) parsed by ``parse``; None when no valid answer came."""
        ...

    def latest_state(self) -> tuple[StateSample, float] | None:
        """The last good state sample and its receive time (``time.monotonic()``)."""
        ...

    def next_unit(self, timeout_s: float) -> AccessUnit | None:
        """The next H.264 access unit of the video, in order, or None after ``timeout_s``. Units the
        consumer did not take in time are dropped oldest first (a gap in ``seq``)."""
        ...

    def start_video(self) -> None: ...

    def stats(self) -> LinkStats: ...

    def close(self) -> None: ...


class _StateSlot(dict[str, Any]):
    """djitellopy's per-drone record (``{"responses": [...], "state": {...}}``) that hands each state
    dict to ``on_state`` the moment djitellopy's receiver stores it: no polling, so no datagram can be
    overwritten by the next one unseen. ``on_state`` must not raise (it runs in djitellopy's thread)."""

    def __init__(self, base: dict[str, Any], on_state: Callable[[object], None]) -> None:
        super().__init__(base)  # the same responses list object
        self._on_state = on_state

    def __setitem__(self, key: str, value: Any) -> None:
        super().__setitem__(key, value)
        if key == "state":
            self._on_state(value)


class _Interrupted(Exception):
    """The exchange in progress was cut short by ``emergency``."""


class _ExceptionToText(logging.Filter):
    """djitellopy logs the exception OBJECT (``LOGGER.error(e)``) when its state thread dies. A handler
    that keeps records (pytest's log capture, a MemoryHandler, a queue) then keeps the exception's
    traceback, its frame, and the dead receiver's still-bound socket on port 8890 — so the restarted
    receiver could never bind. Turning the message into text drops that reference.

    It also lets each kind of djitellopy warning or error (its text up to the first colon) through once:
    it logs one for every bad state datagram, which the port counts itself (``LinkStats``)."""

    def __init__(self) -> None:
        super().__init__()
        self._seen: set[tuple[int, str]] = set()
        self._lock = threading.Lock()

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, BaseException):
            exc = record.msg
            record.msg = f"{type(exc).__name__}: {exc}"
            record.args = None
        if record.levelno < logging.WARNING:
            return True
        kind = (record.levelno, record.getMessage().split(":", 1)[0])
        with self._lock:
            if kind in self._seen:
                return False
            self._seen.add(kind)
        return True


def _install_library_filter(logger: logging.Logger) -> None:
    if not any(isinstance(f, _ExceptionToText) for f in logger.filters):
        logger.addFilter(_ExceptionToText())


def _numeric_host(host: str) -> str:
    try:
        ipaddress.IPv4Address(host)
    except ValueError:
        raise ValueError(
            f"tello host {host!r} must be a numeric IPv4 address (replies are matched by source address)"
        ) from None
    return host


class DjiTelloPort:
    """:class:`TelloPort` on djitellopy 2.5.0; defaults to the emulator on 127.0.0.1:9889."""

    def __init__(
        self,
        drone_id: str,
        host: str = EMULATOR_HOST,
        port: int = EMULATOR_PORT,
        *,
        video_port: int = 11111,
        stale_after_s: float = 0.35,
        quiet_library: bool = True,
        video_queue: int = 90,
    ) -> None:
        from djitellopy import Tello

        self.drone_id = drone_id
        self.host = _numeric_host(host)
        self.port = int(port)
        self.stale_after_s = stale_after_s
        self._Tello = Tello
        _install_library_filter(Tello.LOGGER)
        if quiet_library:
            # djitellopy logs every command at INFO through its own stderr handler; route its
            # warnings and errors through our logging instead.
            Tello.LOGGER.removeHandler(Tello.HANDLER)
            Tello.LOGGER.setLevel(logging.WARNING)
        self.video_port = int(video_port)
        self._tello: Any = Tello(host=self.host, vs_udp=video_port)
        self._tello.address = (self.host, self.port)
        module = self._tello_module()
        module.drones[self.host] = _StateSlot(module.drones[self.host], self._on_state)
        self._lock = threading.Lock()  # one exchange at a time
        self._send_lock = threading.Lock()  # socket writes (emergency does not wait for an exchange)
        self._interrupt = threading.Event()  # set by emergency: the exchange in progress stops waiting
        self._stats_lock = threading.Lock()
        self._stats = LinkStats()
        self._warned: set[str] = set()  # the kinds of bad input warned about (_bad)
        self._resync = False
        self._last_send = 0.0
        self._state: tuple[StateSample, float] | None = None
        self._units: deque[AccessUnit] = deque()
        self._units_cond = threading.Condition()
        self._video_queue = max(1, int(video_queue))
        self.video_dropped = 0  # units the consumer did not take in time
        self._receiver: H264Receiver | None = None
        # every SDK text this port put on the socket, newest last (tests check "nothing was sent")
        self.sent: deque[str] = deque(maxlen=256)
        self._closed = threading.Event()
        self._watcher = threading.Thread(target=self._watch, name=f"tello-watch-{drone_id}", daemon=True)
        self._watcher.start()

    # -- bookkeeping ------------------------------------------------------------------------
    def stats(self) -> LinkStats:
        with self._stats_lock:
            return LinkStats(**vars(self._stats))

    def _count(self, what: str, error: str) -> None:
        with self._stats_lock:
            setattr(self._stats, what, getattr(self._stats, what) + 1)
            self._stats.last_error = error

    def _bad(self, what: str, kind: str, error: str) -> None:
        """Count one bad input in ``LinkStats.<what>``; the first of each ``kind`` is warned about, the
        later ones only counted (a drone, or anything on its address, sending garbage floods no log)."""
        self._count(what, error)
        with self._stats_lock:
            first = kind not in self._warned
            self._warned.add(kind)
        if first:
            log.warning("drone %s: %s: %s (the next ones only counted in %s)", self.drone_id, kind, error, what)

    def _udp(self) -> dict[str, Any] | None:
        drones = self._tello_module().drones
        return drones.get(self.host) if drones is not None else None

    def _tello_module(self) -> Any:
        import djitellopy.tello as module

        return module

    # -- commands ---------------------------------------------------------------------------
    def _drain(self, responses: list[bytes]) -> None:
        while responses:
            data = responses.pop(0)
            self._bad("bad_replies", "drained an unexpected reply", f"{data[:30]!r}")

    def _exchange(self, text: str, timeout_s: float, accept: Callable[[str], bool]) -> tuple[str | None, float]:
        udp = self._udp()
        if udp is None:
            raise RuntimeError(f"drone {self.drone_id}: link closed")
        responses: list[bytes] = udp["responses"]
        with self._lock:
            if self._resync:
                time.sleep(0.3)  # let a late answer to the timed-out command arrive, then drop it
                self._resync = False
            self._drain(responses)
            gap = MIN_COMMAND_GAP_S - (time.monotonic() - self._last_send)
            if gap > 0:
                time.sleep(gap)
            self._interrupt.clear()
            t0 = self._write(text)
            deadline = t0 + timeout_s
            while time.monotonic() < deadline and not self._closed.is_set():
                if self._interrupt.is_set():
                    self._resync = True  # its answer may still come
                    raise _Interrupted(text)
                if not responses:
                    time.sleep(0.005)
                    continue
                data = responses.pop(0)
                try:
                    reply = tello_text.decode_reply(data)
                except TelloParseError as exc:
                    self._bad("bad_replies", "skipped a garbage reply", f"to {text!r}: {exc}")
                    continue
                if accept(reply):
                    return reply, time.monotonic() - t0
                self._bad("bad_replies", "skipped a reply that answers nothing sent", f"{reply[:30]!r} to {text!r}")
            self._resync = True
            return None, time.monotonic() - t0

    def _write(self, text: str) -> float:
        with self._send_lock:
            t = time.monotonic()
            self._tello.send_command_without_return(text)
            self.sent.append(text)
            self._last_send = t
        return t

    def control(self, text: str, timeout_s: float) -> Reply:
        t0 = time.monotonic()
        try:
            reply, dt = self._exchange(text, timeout_s, lambda r: tello_text.is_ok(r) or tello_text.is_error(r))
        except _Interrupted:
            return Reply("interrupted", "interrupted by emergency", text, time.monotonic() - t0)
        if reply is None:
            return Reply("timeout", f"no answer within {timeout_s:.1f} s", text, dt)
        if tello_text.is_ok(reply):
            if text == "takeoff":
                self._tello.is_flying = True
            elif text == "land":
                self._tello.is_flying = False
            return Reply("ok", reply, text, dt)
        return Reply("error", reply, text, dt)

    def send_no_reply(self, text: str) -> None:
        """Send at once, even while an exchange waits for its answer; ``emergency`` ends that wait."""
        self._write(text)
        if text == "emergency":
            self._interrupt.set()
            self._tello.is_flying = False

    def read(self, text: str, parse: Callable[[str], float], timeout_s: float = 3.0) -> float | None:
        def ok(reply: str) -> bool:
            try:
                parse(reply)
            except TelloParseError:
                return False
            return True

        for _ in range(2):  # reads are idempotent: one retry is safe
            try:
                reply, _dt = self._exchange(text, timeout_s, ok)
            except _Interrupted:
                return None
            if reply is not None:
                return parse(reply)
        return None

    def connect(self, state_timeout_s: float = 5.0) -> Reply:
        """``command`` (SDK mode), then wait for a state datagram that arrived after it."""
        t0 = time.monotonic()
        reply = self.control("command", 3.0)
        if reply.outcome != "ok":
            return reply
        if self.video_port != self._Tello.VS_UDP_PORT:
            # several drones on one host: each streams to its own port (Tello EDU SDK ``port``;
            # djitellopy's own change_vs_udp sends the same text)
            ported = self.control(f"port {self._Tello.STATE_UDP_PORT} {self.video_port}", 3.0)
            if ported.outcome != "ok":
                return ported

        def fresh() -> bool:
            st = self.latest_state()
            return st is not None and st[1] >= t0

        deadline = time.monotonic() + state_timeout_s
        while not fresh() and time.monotonic() < deadline and not self._closed.is_set():
            time.sleep(0.02)
        if not fresh():
            return Reply("timeout", f"no state datagram within {state_timeout_s:g} s", "command", reply.duration_s)
        return reply

    # -- state ------------------------------------------------------------------------------
    def latest_state(self) -> tuple[StateSample, float] | None:
        return self._state

    def _state_receiver_alive(self) -> bool:
        return any(t.is_alive() and t.name.endswith(f"({STATE_RECEIVER_NAME})") for t in threading.enumerate())

    def _state_receiver_loop(self) -> None:
        """djitellopy's state receiver, started again each time a bad datagram ends it."""
        failing_since: float | None = None
        while not self._closed.is_set():
            try:
                self._Tello.udp_state_receiver()
            except OSError as exc:  # port still held by the dying receiver: try again shortly
                now = time.monotonic()
                if failing_since is None:
                    failing_since = now
                elif now - failing_since > 2.0:
                    log.warning("drone %s: state receiver cannot bind: %s (retrying)", self.drone_id, exc)
                    self._count("state_restarts", f"state receiver cannot bind: {exc}")
                    failing_since = now
                time.sleep(0.05)
                continue
            failing_since = None
            self._count("state_restarts", "state receiver restarted")
            self._bad("bad_datagrams", "djitellopy's state receiver stopped on a bad datagram", "restarted")

    def _on_state(self, st: object) -> None:
        """Each state dict djitellopy parsed (in its receiver thread): ours to convert, or count."""
        if not isinstance(st, dict) or not st:  # {} = djitellopy's answer to an "ok" datagram
            self._bad("bad_datagrams", "skipped an empty state datagram", f"no fields: {st!r}"[:80])
            return
        try:
            self._state = (tello_text.state_from_fields(st), time.monotonic())
        except TelloParseError as exc:
            self._bad("bad_datagrams", "skipped a bad state datagram", str(exc))

    def _watch(self) -> None:
        restarter: threading.Thread | None = None
        while not self._closed.wait(0.01):
            udp = self._udp()
            if udp is None:
                continue
            if (restarter is None or not restarter.is_alive()) and not self._state_receiver_alive():
                self._count("state_restarts", "state receiver restarted")
                self._bad("bad_datagrams", "djitellopy's state receiver died (bad datagram)", "restarting it")
                restarter = threading.Thread(
                    target=self._state_receiver_loop,
                    name=f"resight-{self.drone_id} ({STATE_RECEIVER_NAME})",
                    daemon=True,
                )
                restarter.start()

    # -- video ------------------------------------------------------------------------------
    def start_video(self) -> None:
        """Receive the video (after a successful ``streamon``); units appear in :meth:`next_unit`.
        Raises OSError naming the port when it cannot be bound."""
        if self._receiver is None:
            self._receiver = H264Receiver(self.drone_id, self.host, self.video_port, self._on_unit)

    def _on_unit(self, unit: AccessUnit) -> None:
        with self._units_cond:
            if len(self._units) >= self._video_queue:
                self._units.popleft()
                self.video_dropped += 1
            self._units.append(unit)
            self._units_cond.notify()

    def next_unit(self, timeout_s: float) -> AccessUnit | None:
        with self._units_cond:
            if not self._units:
                self._units_cond.wait(timeout_s)
            return self._units.popleft() if self._units else None

    def video_stats(self) -> dict[str, float]:
        """The receiver's counters (empty before :meth:`start_video`)."""
        r = self._receiver
        if r is None:
            return {}
        st = r.stats
        return {
            "video.datagrams": float(st.datagrams),
            "video.units": float(st.units),
            "video.keyframes": float(st.keyframes),
            "video.foreign_datagrams": float(st.foreign_datagrams),
            "video.garbage": float(st.garbage),
            "video.dropped_units": float(self.video_dropped),
        }

    def stop_video(self) -> None:
        r, self._receiver = self._receiver, None
        if r is not None:
            r.close()
        self._tello.stream_on = False

    # -- shutdown ---------------------------------------------------------------------------
    def close(self) -> None:
        if self._closed.is_set():
            return
        self._closed.set()
        self._watcher.join(timeout=1.0)
        # end() would land / streamoff through djitellopy's retrying path and hang ~21 s when no drone
        # answers; the service lands explicitly before closing, so clear the flags first.
        self._tello.is_flying = False
        self._tello.stream_on = False
        self.stop_video()
        self._tello.end()
