"""A small user-space TCP proxy that stands in for a network link: latency and a bandwidth cap per
direction, cuts, resets, and byte counters per direction.

``tc netem`` is not available in the test namespaces, so the link between two hosts' Zenoh routers goes
through this instead (the two-host test and ``resight bench link``)::

    link = LinkProxy(listen=("198.18.0.1", 7447), target=("127.0.0.1", 7447))
    link.start()
    link.set_latency(0.050)            # 50 ms each way
    link.cut(True); ...; link.cut(False)
    link.counters()                    # bytes forwarded client → target ("up") and back ("down")

Each accepted connection is dialled through to ``target``. Per direction a reader thread takes what
arrives and stamps it with the time it may leave (arrival + latency); a writer thread sends it then,
no faster than the bandwidth cap (a token bucket with ``burst_bytes`` of credit). While the link is cut
nothing is forwarded: what was sent waits in the proxy (at most ``buffer_bytes`` per direction, then the
reader stops reading and TCP's flow control stalls the sender), as a cable pulled for a few seconds
does to a TCP connection; on restore it flows on, in order. :meth:`reset` closes every connection
(a link that goes away for longer than TCP waits). The threads that open sockets inherit the network
namespace of the thread that called :meth:`start`.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass

log = logging.getLogger(__name__)

CHUNK = 65536


@dataclass(frozen=True)
class Counters:
    """Bytes forwarded so far in each direction, at ``t`` (monotonic seconds)."""

    t: float
    up_bytes: int  # client → target
    down_bytes: int  # target → client
    connections: int  # accepted so far


@dataclass
class Shape:
    """One direction's shaping; changed in place while the proxy runs."""

    latency_s: float = 0.0
    bandwidth_Bps: float | None = None  # None = no cap
    burst_bytes: int = CHUNK


@dataclass
class _Conn:
    """One proxied connection: its two sockets and two directions."""

    client: socket.socket
    upstream: socket.socket
    pipes: tuple[_Pipe, _Pipe]
    done: int = 0

    def close(self) -> None:
        for pipe in self.pipes:
            pipe.close()
        for s in (self.client, self.upstream):
            try:
                s.shutdown(socket.SHUT_RDWR)  # wakes a reader blocked in recv
            except OSError:
                pass
            s.close()


class _Pipe:
    """One direction of one connection: reader thread → timed queue → writer thread."""

    def __init__(self, link: LinkProxy, conn: int, src: socket.socket, dst: socket.socket, up: bool, name: str) -> None:
        self.link, self.conn, self.src, self.dst, self.up = link, conn, src, dst, up
        self.failed = False
        self.queue: deque[tuple[float, bytes]] = deque()
        self.queued = 0
        self.eof = False
        self.closed = False
        self.cond = threading.Condition()
        self.reader = threading.Thread(target=self._read, name=f"{name}:read", daemon=True)
        self.writer = threading.Thread(target=self._write, name=f"{name}:write", daemon=True)

    @property
    def shape(self) -> Shape:
        return self.link.up if self.up else self.link.down

    def start(self) -> None:
        self.reader.start()
        self.writer.start()

    def close(self) -> None:
        with self.cond:
            self.closed = True
            self.cond.notify_all()

    def _read(self) -> None:
        try:
            while True:
                with self.cond:
                    self.cond.wait_for(lambda: self.closed or self.queued < self.link.buffer_bytes)
                    if self.closed:
                        return
                data = self.src.recv(CHUNK)
                with self.cond:
                    if not data:
                        self.eof = True
                    else:
                        self.queue.append((time.monotonic() + self.shape.latency_s, data))
                        self.queued += len(data)
                    self.cond.notify_all()
                if not data:
                    return
        except OSError:
            with self.cond:
                self.eof = True
                self.cond.notify_all()

    def _next(self) -> bytes | None:
        """The next chunk once it is due and the link is up; None at the end."""
        with self.cond:
            while True:
                if self.closed:
                    return None
                if self.queue and not self.link.is_cut():
                    due = self.queue[0][0] - time.monotonic()
                    if due <= 0:
                        _, data = self.queue.popleft()
                        self.queued -= len(data)
                        self.cond.notify_all()
                        return data
                    self.cond.wait(due)
                elif self.eof and not self.queue:
                    return None
                else:
                    self.cond.wait(0.05 if self.queue else None)

    def _write(self) -> None:
        credit, last = 0.0, time.monotonic()
        try:
            while (data := self._next()) is not None:
                view = memoryview(data)
                while view:
                    rate = self.shape.bandwidth_Bps
                    n = len(view)
                    if rate is not None and rate > 0:
                        now = time.monotonic()
                        credit = min(float(self.shape.burst_bytes), credit + (now - last) * rate)
                        last = now
                        if credit < 1.0:
                            time.sleep(min(0.05, (min(n, self.shape.burst_bytes) - credit) / rate))
                            continue
                        n = min(n, int(credit))
                        credit -= n
                    sent = self.dst.send(view[:n])
                    self.link._count(self.up, sent)
                    view = view[sent:]
            self.dst.shutdown(socket.SHUT_WR)  # the peer sees this direction end, the other flows on
        except OSError:
            self.failed = True
        finally:
            self.link._pipe_done(self)


class LinkProxy:
    """A TCP proxy from ``listen`` to ``target`` with per-direction shaping (see the module's docstring)."""

    def __init__(
        self,
        listen: tuple[str, int],
        target: tuple[str, int],
        *,
        latency_s: float = 0.0,
        bandwidth_Bps: float | None = None,
        buffer_bytes: int = 8 << 20,
        dial_timeout_s: float = 5.0,
    ) -> None:
        self.listen_addr, self.target = listen, target
        self.up = Shape(latency_s, bandwidth_Bps)
        self.down = Shape(latency_s, bandwidth_Bps)
        self.buffer_bytes = buffer_bytes
        self.dial_timeout_s = dial_timeout_s
        self._lock = threading.Lock()
        self._cut = threading.Event()
        self._stopping = threading.Event()
        self._up_bytes = self._down_bytes = self._accepted = 0
        self._pipes: set[_Pipe] = set()
        self._conns: dict[int, _Conn] = {}
        self._server: socket.socket | None = None
        self._acceptor: threading.Thread | None = None

    # -- lifecycle ----------------------------------------------------------------------------
    def start(self) -> LinkProxy:
        server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        server.bind(self.listen_addr)
        server.listen(16)
        self._server = server
        self._acceptor = threading.Thread(target=self._accept, name="proxy:accept", daemon=True)
        self._acceptor.start()
        log.info("link proxy %s:%d -> %s:%d", *self.address, *self.target)
        return self

    @property
    def address(self) -> tuple[str, int]:
        """Where the proxy listens (the real port when ``listen`` asked for port 0)."""
        if self._server is None:
            raise RuntimeError("the proxy is not started")
        host, port = self._server.getsockname()[:2]
        return str(host), int(port)

    def stop(self) -> None:
        self._stopping.set()
        if self._server is not None:
            try:
                self._server.shutdown(socket.SHUT_RDWR)  # wakes the blocked accept (close alone does not)
            except OSError:
                pass
            self._server.close()
        self.reset()
        if self._acceptor is not None:
            self._acceptor.join(timeout=2.0)

    def __enter__(self) -> LinkProxy:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    # -- faults -------------------------------------------------------------------------------
    def set_latency(self, up_s: float, down_s: float | None = None) -> None:
        """Delay added to each direction from now on (``down_s`` defaults to ``up_s``)."""
        self.up.latency_s = up_s
        self.down.latency_s = up_s if down_s is None else down_s

    def set_bandwidth(self, up_Bps: float | None, down_Bps: float | None = None) -> None:
        """Cap of each direction in bytes per second (None: no cap; ``down_Bps`` defaults to ``up_Bps``)."""
        self.up.bandwidth_Bps = up_Bps
        self.down.bandwidth_Bps = up_Bps if down_Bps is None else down_Bps

    def cut(self, on: bool) -> None:
        """While cut nothing is forwarded either way (held, then delivered in order on restore)."""
        if on:
            self._cut.set()
        else:
            self._cut.clear()
        for pipe in self._snapshot_pipes():
            with pipe.cond:
                pipe.cond.notify_all()

    def is_cut(self) -> bool:
        return self._cut.is_set()

    def reset(self) -> None:
        """Close every connection now (both ends see the connection end)."""
        with self._lock:
            conns = list(self._conns.values())
            self._conns.clear()
        for conn in conns:
            conn.close()

    # -- counters -----------------------------------------------------------------------------
    def counters(self) -> Counters:
        with self._lock:
            return Counters(time.monotonic(), self._up_bytes, self._down_bytes, self._accepted)

    def open_connections(self) -> int:
        with self._lock:
            return len(self._conns)

    def _count(self, up: bool, n: int) -> None:
        with self._lock:
            if up:
                self._up_bytes += n
            else:
                self._down_bytes += n

    # -- internals ----------------------------------------------------------------------------
    def _snapshot_pipes(self) -> list[_Pipe]:
        with self._lock:
            return list(self._pipes)

    def _accept(self) -> None:
        assert self._server is not None
        while not self._stopping.is_set():
            try:
                client, peer = self._server.accept()
            except OSError:
                return
            try:
                upstream = socket.create_connection(self.target, timeout=self.dial_timeout_s)
            except OSError as exc:
                log.warning("link proxy: cannot reach %s:%d for %s: %s", *self.target, peer, exc)
                client.close()
                continue
            upstream.settimeout(None)
            for s in (client, upstream):
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            name = f"proxy:{peer[0]}:{peer[1]}"
            with self._lock:
                self._accepted += 1
                cid = self._accepted
                up = _Pipe(self, cid, client, upstream, True, name + ":up")
                down = _Pipe(self, cid, upstream, client, False, name + ":down")
                self._pipes.update((up, down))
                self._conns[cid] = _Conn(client, upstream, (up, down))
            up.start()
            down.start()

    def _pipe_done(self, pipe: _Pipe) -> None:
        """A direction ended: once both have (or one failed), the connection's sockets are closed."""
        with self._lock:
            self._pipes.discard(pipe)
            conn = self._conns.get(pipe.conn)
            if conn is None:
                return
            conn.done += 1
            last = conn.done == 2 or pipe.failed
            if last:
                del self._conns[pipe.conn]
        if last:
            conn.close()
