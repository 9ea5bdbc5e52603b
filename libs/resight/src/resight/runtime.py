"""Service runtime: liveliness token, 1 Hz health heartbeat, SIGINT/SIGTERM shutdown, logging.

A service's ``__main__`` is a few lines::

    def main() -> None:
        settings = MySettings()                       # fail fast on bad values
        run_service("tracker", lambda node: TrackerService(node, settings))
"""

from __future__ import annotations

import ctypes
import faulthandler
import logging
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from typing import Protocol, cast

import psutil

from resight import logs, malloc
from resight.bus import keys
from resight.bus.node import Node
from resight.settings import BusSettings
from resight.v1 import common_pb2, health_pb2

log = logging.getLogger(__name__)


class Service(Protocol):
    def start(self) -> None: ...

    def close(self) -> None: ...


class HasCounters(Protocol):
    def health_counters(self) -> dict[str, float]: ...


class Heartbeat:
    """Declares ``resight/alive/{service}/{instance}`` and publishes ServiceHealth at 1 Hz."""

    def __init__(
        self, node: Node, service: str, instance: str, period_s: float = 1.0, counters: HasCounters | None = None
    ) -> None:
        self.node, self.service, self.instance, self.period_s = node, service, instance, period_s
        self.counters = counters  # a service's own counts, sent with every heartbeat
        self.status = "ok"
        self._t0 = time.monotonic()
        self._proc = psutil.Process()
        self._proc.cpu_percent(None)
        self._pub = node.publisher(keys.health(service, instance), health_pb2.ServiceHealth)
        self._token = node.liveliness_token(keys.alive(service, instance))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="heartbeat", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def snapshot(self) -> health_pb2.ServiceHealth:
        now = time.monotonic()
        rates = []
        for c in self.node.counters():
            c.sample_rate(now)
            if c.key != self._pub.key:
                rates.append(c.to_proto())
        mem = self._proc.memory_info().rss / 1e6
        return health_pb2.ServiceHealth(
            header=common_pb2.Header(stamp_ns=time.time_ns()),
            service=self.service,
            instance=self.instance,
            pid=os.getpid(),
            host=socket.gethostname(),
            uptime_s=now - self._t0,
            cpu_pct=self._proc.cpu_percent(None),
            rss_mb=mem,
            rates=rates,
            status=self.status,
            counters=self.counters.health_counters() if self.counters is not None else {},
        )

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                self._pub.put(self.snapshot())
            except Exception as exc:  # the session is closing
                log.debug("heartbeat put failed: %s", exc)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


def die_with_launcher() -> None:
    """SIGTERM this process when the launcher that started it dies (``RESIGHT_LAUNCHER_PID``, set by
    the launcher; Linux's PR_SET_PDEATHSIG). Asked here, after exec, not in a preexec function of the
    threaded launcher. A launcher already gone by now is not this process's parent any more: stop."""
    pid = os.environ.get("RESIGHT_LAUNCHER_PID", "")
    if not pid.isdigit() or not sys.platform.startswith("linux"):
        return
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return
    prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG
    if os.getppid() != int(pid):
        os.kill(os.getpid(), signal.SIGTERM)


def install_stop_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM (containers stop with SIGTERM)."""
    stop = threading.Event()

    def _handler(signum: int, _frame: object) -> None:
        log.info("received %s, shutting down", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGINT, _handler)
    signal.signal(signal.SIGTERM, _handler)
    return stop


def stand_by(name: str, prepare: Callable[[], None] | None) -> bool:
    """A standby: warm up, then wait for the launcher's ``go`` (True) or anything else (False)."""
    t0 = time.monotonic()
    if prepare is not None:
        prepare()
    log.info("%s standing by (pid %d, ready in %.1f s): takes over when the running one exits",
             name, os.getpid(), time.monotonic() - t0)  # fmt: skip
    try:
        line = sys.stdin.readline()
    except (OSError, ValueError, KeyboardInterrupt):
        return False
    if line.strip() != "go":
        return False
    from resight.launcher.standby import leave_idle

    leave_idle()  # warmed up under SCHED_IDLE (where it may): the service runs at normal priority
    log.info("%s: standby taking over (pid %d)", name, os.getpid())
    return True


def run_service(
    name: str,
    factory: Callable[[Node], Service],
    *,
    bus: BusSettings | None = None,
    instance: str | None = None,
    stop: threading.Event | None = None,
    prepare: Callable[[], None] | None = None,
) -> None:
    """Open the session, start the service with a heartbeat, wait for a stop signal, close.

    ``prepare``: what the service would otherwise load on its first use (JIT kernels, lazily imported
    libraries). A standby process (``RESIGHT_STANDBY=1``, started by the launcher) runs it, then waits
    for ``go`` on its stdin before it opens its session; any other line or end of file ends it quietly."""
    die_with_launcher()
    malloc.keep_frames_in_heap()  # frames of a few MB reuse the heap's pages (resight.malloc)
    logs.configure(name)
    # `kill -USR1 <pid>` prints every thread's stack to stderr (the launcher prefixes it): a stuck
    # service can be diagnosed in place
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    if os.environ.get("RESIGHT_STANDBY") == "1" and not stand_by(name, prepare):
        return
    bus = bus or BusSettings()
    instance = instance or os.environ.get("RESIGHT_INSTANCE", "0")
    stop = stop or install_stop_signals()
    node = Node(bus)
    service: Service | None = None
    heartbeat: Heartbeat | None = None
    try:
        service = factory(node)
        service.start()
        counters = cast(HasCounters, service) if hasattr(service, "health_counters") else None
        heartbeat = Heartbeat(node, name, instance, counters=counters)
        heartbeat.start()
        log.info("%s/%s started (pid %d)", name, instance, os.getpid())
        stop.wait()
    finally:
        if heartbeat is not None:
            heartbeat.close()
        if service is not None:
            service.close()
        node.close()
        log.info("%s/%s stopped", name, instance)
