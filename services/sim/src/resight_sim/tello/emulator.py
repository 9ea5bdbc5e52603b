"""Tello SDK 2.0 emulator on UDP, backed by a drone of a (real-time) Simulation.

- Address: loopback by default (127.0.0.1:9889 — djitellopy binds 8889 itself, so a client on the
  same network namespace needs the emulator on another port), or, as a real Tello sits on its own
  Wi-Fi, an address of its own in 198.18.0.0/15 (RFC 2544's benchmarking range: addresses that exist
  only inside network namespaces a test creates, joined by a veth pair) on the Tello's own port 8889,
  so an unmodified Tello SDK client flies it with nothing but the drone's address. No other address
  is accepted (nothing may talk to a real network).
- Commands: UDP text to ``host:port``; replies go back to the sender. Motion replies (``ok``) are
  sent when the manoeuvre ends.
- State: after ``command``, the state string at ``state_hz`` to port 8890 of whoever sent
  ``command`` (or the port set with ``port <state> <video>``), sent from the emulator's own address
  so a client with several drones can tell them apart.
- Video: after ``streamon``, H.264 (Annex B) access units cut into 1460-byte datagrams to port
  11111 of whoever sent ``command``. Frames are rendered at ``render_hz`` (the service's default: every video
  frame) and encoded at ``video_fps``; when ``render_hz`` < ``video_fps`` the last rendered frame
  is encoded again.
- One emulator per drone and address (127.0.0.1, 127.0.0.2, ...; 198.18.0.1, 198.18.0.2, ...).
"""

from __future__ import annotations

import ipaddress
import logging
import socket
import threading
import time

from resight_sim.realtime import RealtimeRunner
from resight_sim.tello.video import H264Encoder, datagrams

log = logging.getLogger(__name__)

STATE_PORT = 8890
VIDEO_PORT = 11111


NAMESPACE_NET = ipaddress.ip_network("198.18.0.0/15")  # addresses of test network namespaces only


def check_host(host: str) -> str:
    """``host`` when the emulator may listen there: a loopback address, or one in 198.18.0.0/15."""
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        raise ValueError(f"emulator host must be a numeric IPv4 address, got {host!r}") from None
    if not (ip.is_loopback or ip in NAMESPACE_NET):
        raise ValueError(
            f"emulator host {host} is neither a loopback address (127.0.0.0/8) nor in {NAMESPACE_NET} "
            "(addresses that exist only inside network namespaces)"
        )
    return host


def _allowed_peer(host: str, peer: str) -> bool:
    """A loopback emulator answers loopback clients; one on a namespace address, clients in that range."""
    ip = ipaddress.ip_address(peer)
    return ip.is_loopback if ipaddress.ip_address(host).is_loopback else ip in NAMESPACE_NET


class TelloEmulator:
    def __init__(
        self,
        runner: RealtimeRunner,
        drone_id: str,
        host: str = "127.0.0.1",
        port: int = 9889,
        state_hz: float = 10.0,
        video_fps: int = 30,
        render_hz: float = 30.0,
    ) -> None:
        self.runner = runner
        self.drone_id = drone_id
        self.host = check_host(host)
        self.state_hz = state_hz
        self.video_fps = video_fps
        self.render_hz = min(render_hz, float(video_fps))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.port = self.sock.getsockname()[1]
        self.sock.settimeout(0.01)
        self._client: tuple[str, int] | None = None  # where replies go (last sender)
        self._client_ip: str | None = None  # where state and video go (whoever sent `command`)
        self._state_port = STATE_PORT
        self._video_port = VIDEO_PORT
        self._streaming = False
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.frames_sent = 0
        self.bad_datagrams = 0

    def start(self) -> None:
        for name, fn in (
            ("tello-cmd", self._serve),
            ("tello-state", self._state_loop),
            ("tello-video", self._video_loop),
        ):
            t = threading.Thread(target=fn, name=f"{name}-{self.drone_id}", daemon=True)
            t.start()
            self._threads.append(t)
        log.info("Tello emulator for drone %s on udp %s:%d", self.drone_id, self.host, self.port)

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=3.0)
        self.sock.close()

    # --- commands ---------------------------------------------------------------------------
    def _send(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            self.sock.sendto(data, addr)
        except OSError as exc:
            log.debug("send to %s failed: %s", addr, exc)

    def _serve(self) -> None:
        while not self._stop.is_set():
            self._deliver_motion_reply()
            try:
                data, addr = self.sock.recvfrom(2048)
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            if not _allowed_peer(self.host, addr[0]):
                continue
            try:
                text = data.decode("utf-8")
            except UnicodeDecodeError:
                self.bad_datagrams += 1
                self._send(b"error", addr)
                continue
            self._client = addr
            words = text.strip().split()
            if words and words[0] == "command":
                self._client_ip = addr[0]
            with self.runner.lock:
                reply = self.runner.sim.drone_send(self.drone_id, text)
            if words and words[0] == "streamon" and reply == "ok":
                self._streaming = True
            elif words and words[0] == "streamoff" and reply == "ok":
                self._streaming = False
            elif words and words[0] == "port" and reply == "ok":
                self._state_port, self._video_port = int(words[1]), int(words[2])
            if reply is not None:
                self._send(reply.encode("utf-8"), addr)
            if words and words[0] == "command" and reply == "ok":
                self._send_state()  # the first state packet right away (djitellopy waits 1 s)

    def _deliver_motion_reply(self) -> None:
        with self.runner.lock:
            reply = self.runner.sim.drone_reply(self.drone_id)
        if reply is not None and self._client is not None:
            self._send(reply.encode("utf-8"), self._client)

    # --- state ------------------------------------------------------------------------------
    def _send_state(self) -> None:
        ip = self._client_ip
        with self.runner.lock:
            sdk = self.runner.sim.drone(self.drone_id).sdk_mode
            text = self.runner.sim.drone_state_string(self.drone_id) if sdk and ip else None
        if text is not None and ip is not None:
            self._send(text.encode("ascii"), (ip, self._state_port))

    def _state_loop(self) -> None:
        period = 1.0 / self.state_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            next_t += period
            self._stop.wait(max(0.0, next_t - time.monotonic()))
            if time.monotonic() - next_t > 1.0:
                next_t = time.monotonic()
            self._send_state()

    # --- video ------------------------------------------------------------------------------
    def _video_loop(self) -> None:
        encoder: H264Encoder | None = None
        frame = None
        period = 1.0 / self.video_fps
        render_every = max(1, round(self.video_fps / self.render_hz))
        n = 0
        next_t = time.monotonic()
        while not self._stop.is_set():
            if not self._streaming or self._client_ip is None:
                encoder, frame, n = None, None, 0
                self._stop.wait(0.05)
                next_t = time.monotonic()
                continue
            if encoder is None:
                encoder = H264Encoder(fps=self.video_fps, gop=self.video_fps)
            if frame is None or n % render_every == 0:
                with self.runner.lock:  # snapshot under the lock, render outside it
                    sim = self.runner.sim  # the same world for both (a reset may swap it in between)
                    snap = sim.drone_snapshot(self.drone_id)
                frame = sim.drone_video_frame(self.drone_id, snap)
            au = encoder.encode(frame)
            n += 1
            addr = (self._client_ip, self._video_port)
            for dg in datagrams(au):
                self._send(dg, addr)
            self.frames_sent += 1
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -0.5:
                next_t = time.monotonic()  # fell behind: do not burst
            self._stop.wait(max(0.0, delay))
