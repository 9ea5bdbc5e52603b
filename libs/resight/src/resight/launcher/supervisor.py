"""Run the host's Zenoh router and supervise one OS process per service.

The router is a child too (:mod:`resight.launcher.router`), started first and supervised like the services,
its standby included; the launcher's own session (its heartbeat) is a client of it. A router killed with
``kill -9`` is replaced at once and the clients, retrying every ``RESIGHT_BUS_RECONNECT_S``, find the new one.

Each child is ``sys.executable -m <module>`` in its own process group (so a terminal's Ctrl-C reaches
only the launcher, and stopping a child also stops whatever it spawned), with its stdout and stderr
merged and every line prefixed ``[name] ``. A child that exits while the stack is up is restarted
after a back-off: 0.1 s first, doubling up to 10 s, reset once it has stayed up for 30 s.

:meth:`Launcher.stop` sends SIGTERM to every child's process group, SIGKILL after 4 s, and then
kills any descendant that escaped its group, so nothing is left behind.

Standby processes: for the services named in ``spares`` (``RESIGHT_LAUNCHER_SPARES``), once the stack has
been up ``spare_delay_s`` a second process of the service is started with ``RESIGHT_STANDBY=1``: it
imports and warms up everything (:func:`resight.runtime.run_service`'s ``prepare``), then waits on its
stdin. When the running one exits, the standby is told ``go`` and takes over within a fraction of a second
(no interpreter start, no imports, no JIT caches to load), and a new standby is started ``spare_delay_s``
later. A standby has no session; it warms up under SCHED_IDLE where it may (:mod:`resight.launcher.standby`)
and then costs memory only.
"""

from __future__ import annotations

import json
import logging
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import psutil
import zenoh

from resight.bus.node import Node
from resight.launcher import router
from resight.launcher.profiles import ServiceSpec
from resight.runtime import Heartbeat
from resight.settings import BusSettings

log = logging.getLogger(__name__)

ROUTER = "router"  # the name of the launcher's router child


@dataclass(frozen=True)
class RestartPolicy:
    first_s: float = 0.1
    max_s: float = 10.0
    reset_after_s: float = 30.0

    def next_delay(self, previous_s: float | None, uptime_s: float) -> float:
        """Delay before the next restart, given the previous delay and how long the child ran."""
        if previous_s is None or uptime_s >= self.reset_after_s:
            return self.first_s
        return min(previous_s * 2.0, self.max_s)


def client_endpoint(listen: str) -> str:
    """The endpoint a local child should connect to for a router listening on ``listen``."""
    proto, _, rest = listen.partition("/")
    host, _, port = rest.rpartition(":")
    port = port.split("#", 1)[0]
    if host in ("0.0.0.0", "[::]", ""):
        host = "127.0.0.1"
    return f"{proto}/{host}:{port}"


@dataclass
class Child:
    spec: ServiceSpec
    proc: subprocess.Popen[bytes] | None = None
    started_at: float = 0.0
    restarts: int = 0
    delay_s: float | None = None
    restart_at: float | None = None
    last_exit: int | None = None
    reader: threading.Thread | None = None
    history: list[int] = field(default_factory=list)  # pids, oldest first
    spare: subprocess.Popen[bytes] | None = None  # a standby process of the service, ready to take over
    spare_reader: threading.Thread | None = None
    spare_at: float | None = None  # when to start the next standby (None: this service has none)
    takeovers: int = 0  # exits answered by the standby taking over

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None and self.proc.poll() is None else None


def default_launcher_id(zid: str, hostname: str | None = None) -> str:
    """The launcher's identity when ``RESIGHT_LAUNCHER_ID`` is not set: the host's name and the first 6
    characters of its router's Zenoh id (``rover-1a2b3c``), so two hosts' launchers — or two on one host
    (network namespaces and containers share a hostname) — announce themselves apart. Characters a key
    chunk cannot hold become ``_``."""
    host = hostname if hostname is not None else socket.gethostname()
    host = re.sub(r"[/*$?#\s]", "_", host.split(".")[0]) or "host"
    return f"{host}-{zid[:6]}"


class Launcher:
    """``start()`` opens the router and the children; ``wait(stop)`` supervises until ``stop`` is set;
    ``stop()`` takes everything down. Also a context manager."""

    def __init__(
        self,
        specs: Sequence[ServiceSpec],
        bus: BusSettings,
        *,
        run_dir: Path,
        data_dir: Path,
        instance: str = "0",
        launcher_id: str | None = None,
        out: IO[str] | None = None,
        extra_env: Mapping[str, str] | None = None,
        restart: RestartPolicy | None = None,
        term_timeout_s: float = 4.0,
        poll_s: float = 0.05,
        spares: Sequence[str] = (),
        spare_delay_s: float = 10.0,
    ) -> None:
        if bus.mode != "router":
            raise ValueError(f"the launcher's session must be mode=router, got {bus.mode!r}")
        names = [s.name for s in specs]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate service names in {names}")
        if ROUTER in names:
            raise ValueError(f"{ROUTER!r} is the launcher's own child: no service may be called so")
        self.bus = bus
        try:
            listen = json.loads(bus.zenoh_config().get_json("listen/endpoints") or "[]")
        except zenoh.ZError as exc:
            raise ValueError(f"RESIGHT_ROUTER_CONFIG_FILE / RESIGHT_BUS_CONFIG_FILE: bad Zenoh config: {exc}") from exc
        if isinstance(listen, dict):  # per-mode form {router: [...], peer: [...]}
            listen = listen.get("router", [])
        if not listen:
            raise ValueError("the launcher's router has no listen endpoint (RESIGHT_BUS_LISTEN)")
        self.listen_all = [str(e) for e in listen]
        self.listen = self.listen_all[0]
        self.router_endpoint = client_endpoint(self.listen)
        self.run_dir, self.data_dir = run_dir, data_dir
        self.instance = instance  # the children's RESIGHT_INSTANCE
        self._launcher_id = launcher_id
        self.launcher_id = launcher_id or ""  # its own (resight/alive/launcher/<id>), known once started
        self.out = out if out is not None else sys.stdout
        self.extra_env = dict(extra_env or {})
        self.restart = restart or RestartPolicy()
        self.term_timeout_s = term_timeout_s
        self.poll_s = poll_s
        # the router first: the services connect to it
        router_spec = ServiceSpec(ROUTER, "resight.launcher.router", {router.ENV: router.settings_env(bus)})
        self.children: dict[str, Child] = {ROUTER: Child(router_spec)}
        self.children.update((s.name, Child(s)) for s in specs)
        names.append(ROUTER)
        unknown = sorted(set(spares) - set(names))
        if unknown:
            raise ValueError(f"RESIGHT_LAUNCHER_SPARES: no such service in this stack: {', '.join(unknown)}")
        self.spares = tuple(spares)
        self.spare_delay_s = spare_delay_s
        self.session: zenoh.Session | None = None
        self.node: Node | None = None
        self._out_lock = threading.Lock()
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._supervisor: threading.Thread | None = None
        self._heartbeat: Heartbeat | None = None

    # -- output -------------------------------------------------------------------------------
    def emit(self, line: str) -> None:
        with self._out_lock:
            try:
                self.out.write(line if line.endswith("\n") else line + "\n")
                self.out.flush()
            except (ValueError, OSError):  # output closed (detached log rotated, pipe gone)
                pass

    def _pump(self, name: str, stream: IO[bytes]) -> None:
        prefix = f"[{name}] "
        for raw in iter(stream.readline, b""):
            self.emit(prefix + raw.decode("utf-8", "replace").rstrip("\n"))
        stream.close()

    # -- lifecycle ----------------------------------------------------------------------------
    def start(self) -> None:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self._check_listen_free()
        first = self.children[ROUTER]
        self._spawn(first)
        self.session = self._join_router(first)
        self.node = Node(self._client_bus(), session=self.session)
        self.launcher_id = self._launcher_id or default_launcher_id(str(self.session.info.zid()))
        self._heartbeat = Heartbeat(self.node, "launcher", self.launcher_id, counters=self)
        self._heartbeat.start()
        log.info("router listening on %s", self.listen)
        now = time.monotonic()
        for i, child in enumerate(self.children.values()):
            if child is not first:
                self._spawn(child)
            if child.spec.name in self.spares:  # after the stack is up, one at a time
                child.spare_at = now + self.spare_delay_s + 2.0 * i
        self._supervisor = threading.Thread(target=self._supervise, name="supervisor", daemon=True)
        self._supervisor.start()

    def _check_listen_free(self) -> None:
        """RuntimeError naming the endpoint when another process listens there already (the router
        child would fail, and the launcher's client session would join that other router)."""
        for ep in self.listen_all:
            proto, _, rest = ep.partition("/")
            host, _, port = rest.split("#", 1)[0].rpartition(":")
            if proto != "tcp" or not port.isdigit():
                continue
            host = host.strip("[]") or "0.0.0.0"
            family = socket.AF_INET6 if ":" in host else socket.AF_INET
            with socket.socket(family, socket.SOCK_STREAM) as sock:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                try:
                    sock.bind((host, int(port)))
                except OSError as exc:
                    raise RuntimeError(
                        f"cannot open the router on {ep} (RESIGHT_BUS_LISTEN): {exc.strerror or exc}"
                    ) from None

    def _client_bus(self) -> BusSettings:
        return BusSettings(
            mode="client", connect=[self.router_endpoint], listen=[], key_prefix=self.bus.key_prefix,
            config_file=None, connect_timeout_s=0.5, reconnect_s=self.bus.reconnect_s,
        )  # fmt: skip

    def _join_router(self, child: Child, timeout_s: float = 15.0) -> zenoh.Session:
        """The launcher's client session, once the router child listens; RuntimeError naming why not
        (the router exited: its own output says why, e.g. the endpoint in use)."""
        deadline = time.monotonic() + timeout_s
        conf = self._client_bus().zenoh_config()
        while True:
            try:
                return zenoh.open(conf)
            except zenoh.ZError as exc:
                proc = child.proc
                if proc is not None and proc.poll() is not None:
                    raise RuntimeError(
                        f"cannot open the router on {self.listen} (RESIGHT_BUS_LISTEN): it exited with "
                        f"{_describe_exit(proc.returncode)} (its output is above)"
                    ) from exc
                if time.monotonic() > deadline:
                    raise RuntimeError(f"the router on {self.listen} did not answer within {timeout_s:.0f} s") from exc

    def child_env(self, spec: ServiceSpec) -> dict[str, str]:
        env = dict(os.environ)
        env.update(self.extra_env)
        env.update(spec.env)
        env.update(
            {
                "RESIGHT_BUS_MODE": "client",
                "RESIGHT_BUS_CONNECT": self.router_endpoint,
                "RESIGHT_BUS_LISTEN": "",
                "RESIGHT_RUN_DIR": str(self.run_dir),
                "RESIGHT_DATA_DIR": str(self.data_dir),
                "RESIGHT_SERVICE_NAME": spec.name,
                "RESIGHT_INSTANCE": env.get("RESIGHT_INSTANCE_" + spec.name.upper(), self.instance),
                "PYTHONUNBUFFERED": "1",
                "RESIGHT_LAUNCHER_PID": str(os.getpid()),
            }
        )
        # A config file is the router's business; children only need the endpoint.
        env.pop("RESIGHT_BUS_CONFIG_FILE", None)
        return env

    def health_counters(self) -> dict[str, float]:
        with self._lock:
            ready = sum(c.spare is not None and c.spare.poll() is None for c in self.children.values())
            return {
                "launcher.spares_ready": float(ready),
                "launcher.takeovers": float(sum(c.takeovers for c in self.children.values())),
                "launcher.restarts": float(sum(c.restarts for c in self.children.values())),
            }

    def _popen(self, spec: ServiceSpec, standby: bool) -> subprocess.Popen[bytes]:
        env = self.child_env(spec)
        if standby:
            env["RESIGHT_STANDBY"] = "1"
        # a standby warms up under SCHED_IDLE where it may (resight.launcher.standby)
        argv = (
            [sys.executable, "-m", "resight.launcher.standby", spec.module]
            if standby
            else [sys.executable, "-m", spec.module]
        )
        return subprocess.Popen(
            argv,
            env=env,
            stdin=subprocess.PIPE if standby else subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            # no preexec function: Python code between fork and exec in this threaded process can
            # deadlock (the child tears down the other threads' objects: a PyAV scaler's dealloc hung
            # in pthread_cond_destroy); the child asks for PDEATHSIG itself (runtime.die_with_launcher)
            start_new_session=True,
        )

    def _spawn_spare(self, child: Child) -> None:
        proc = self._popen(child.spec, standby=True)
        assert proc.stdout is not None
        child.spare, child.spare_at = proc, None
        child.spare_reader = threading.Thread(
            target=self._pump, args=(child.spec.name, proc.stdout), name=f"out:{child.spec.name}:spare", daemon=True
        )
        child.spare_reader.start()
        log.info("started a standby %s (pid %d)", child.spec.name, proc.pid)

    def _take_over(self, child: Child, now: float) -> bool:
        """The standby of ``child`` takes over from the process that exited; False when it cannot."""
        spare, child.spare = child.spare, None
        if spare is None or spare.poll() is not None or spare.stdin is None:
            return False
        try:
            spare.stdin.write(b"go\n")
            spare.stdin.close()
        except OSError:
            return False
        child.proc, child.reader, child.started_at, child.restart_at = spare, child.spare_reader, now, None
        child.spare_reader = None
        child.history.append(spare.pid)
        child.restarts += 1
        child.takeovers += 1
        child.spare_at = now + self.spare_delay_s
        return True

    def _spawn(self, child: Child) -> None:
        spec = child.spec
        proc = self._popen(spec, standby=False)
        assert proc.stdout is not None
        child.proc, child.started_at, child.restart_at = proc, time.monotonic(), None
        child.history.append(proc.pid)
        child.reader = threading.Thread(
            target=self._pump, args=(spec.name, proc.stdout), name=f"out:{spec.name}", daemon=True
        )
        child.reader.start()
        log.info("started %s (pid %d)", spec.name, proc.pid)

    def _supervise(self) -> None:
        while not self._stopping.wait(self.poll_s):
            now = time.monotonic()
            with self._lock:
                if self._stopping.is_set():
                    return
                for child in self.children.values():
                    self._check(child, now)

    def _check(self, child: Child, now: float) -> None:
        spare = child.spare
        if spare is not None and spare.poll() is not None:  # a standby that died standing by
            log.warning("standby %s exited with %s; another in %.0f s", child.spec.name,
                        _describe_exit(spare.returncode), self.spare_delay_s)  # fmt: skip
            self._reap_group(spare.pid)
            child.spare, child.spare_at = None, now + self.spare_delay_s
        proc = child.proc
        if proc is not None and child.restart_at is None:
            code = proc.poll()
            if code is None:
                if child.spare is None and child.spare_at is not None and now >= child.spare_at:
                    self._spawn_spare(child)
                return
            uptime = now - child.started_at
            child.last_exit = code
            self._reap_group(proc.pid)
            if self._take_over(child, now):
                assert child.proc is not None
                log.warning(
                    "%s exited with %s after %.1f s; its standby (pid %d) took over",
                    child.spec.name,
                    _describe_exit(code),
                    uptime,
                    child.proc.pid,
                )
                return
            child.delay_s = self.restart.next_delay(child.delay_s, uptime)
            child.restart_at = now + child.delay_s
            log.warning(
                "%s exited with %s after %.1f s; restarting in %.2f s",
                child.spec.name,
                _describe_exit(code),
                uptime,
                child.delay_s,
            )
        if child.restart_at is not None and now >= child.restart_at:
            child.restarts += 1
            self._spawn(child)

    def _reap_group(self, pgid: int) -> None:
        """Kill what a dead child left behind in its process group."""
        try:
            os.killpg(pgid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass

    def wait(self, stop: threading.Event) -> None:
        """Supervise until ``stop`` is set (by a signal handler), then stop everything."""
        stop.wait()
        self.stop()

    def stop(self) -> None:
        """SIGTERM every service's group, SIGKILL after ``term_timeout_s``; then the router's the same
        way (the services close over a live bus: drone_link lands a flying drone, the map store
        flushes), then the launcher's session."""
        with self._lock:
            if self._stopping.is_set():
                return
            self._stopping.set()
        if self._supervisor is not None:
            self._supervisor.join(timeout=2.0)
        last = self.children.get(ROUTER)
        for group in ([c for c in self.children.values() if c is not last], [last] if last else []):
            procs = [c.proc for c in group if c.proc is not None]
            procs += [c.spare for c in group if c.spare is not None]
            self._terminate(procs)
            for c in group:
                for reader in (c.reader, c.spare_reader):
                    if reader is not None:
                        reader.join(timeout=1.0)
        if self._heartbeat is not None:
            self._heartbeat.close()
        if self.node is not None:
            self.node.close()
        if self.session is not None:
            self.session.close()  # type: ignore[no-untyped-call]
            self.session = None
        log.info("stack stopped")

    def _terminate(self, procs: list[subprocess.Popen[bytes]]) -> None:
        descendants = _descendants([p.pid for p in procs])
        for p in procs:
            if p.poll() is None:
                _signal_group(p.pid, signal.SIGTERM)
        deadline = time.monotonic() + self.term_timeout_s
        for p in procs:
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("pid %d ignored SIGTERM for %.0f s; killing it", p.pid, self.term_timeout_s)
        for p in procs:
            _signal_group(p.pid, signal.SIGKILL)  # also whatever is left in the group
            if p.poll() is None:
                p.kill()
            try:
                p.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                log.error("pid %d survived SIGKILL", p.pid)
        for d in descendants:  # escaped their group (setsid): kill them too
            try:
                if d.is_running():
                    d.kill()
            except psutil.Error:
                pass

    def pids(self) -> dict[str, int | None]:
        """Every child's pid, the router's under ``"router"``."""
        return {name: c.pid for name, c in self.children.items()}

    def __enter__(self) -> Launcher:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _describe_exit(code: int) -> str:
    if code < 0:
        try:
            return f"signal {signal.Signals(-code).name}"
        except ValueError:
            return f"signal {-code}"
    return f"code {code}"


def _signal_group(pgid: int, sig: signal.Signals) -> None:
    try:
        os.killpg(pgid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def _descendants(pids: Sequence[int]) -> list[psutil.Process]:
    out: list[psutil.Process] = []
    for pid in pids:
        try:
            out.extend(psutil.Process(pid).children(recursive=True))
        except psutil.Error:
            continue
    return out
