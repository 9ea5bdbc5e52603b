"""Two hosts over one link: a rover host and a ground host in network namespaces joined by a veth pair,
the Zenoh routers' link through :class:`resight.testing.proxy.LinkProxy`.

What runs where (as a user sets it up, ``deploy/zenoh/*.json5`` and ``resight up``):

- **rover** (198.18.0.1, this process's own network namespace): ``resight up --profile rover`` with
  ``RESIGHT_ROUTER_CONFIG_FILE=deploy/zenoh/rover.json5`` (its router on ``tcp/127.0.0.1:7447``), and the
  simulator beside it, ``resight sim run``, sharing the launcher's ``RESIGHT_RUN_DIR`` (the rover base's
  pseudo-terminal link is there) and its router. The rover's LAN listener, ``198.18.0.1:7447``, is the
  proxy, which forwards to the router on loopback: every byte between the hosts crosses the proxy
  (the router listens on nothing the ground could reach directly).
- **ground** (198.18.0.2, a namespace of its own): ``resight up --profile ground`` with
  ``RESIGHT_ROUTER_CONFIG_FILE=deploy/zenoh/ground.json5`` and ``RESIGHT_ROUTER_CONNECT=tcp/198.18.0.1:7447``
  (map store, renderer, dashboard on its loopback port 8080, the Foxglove bridge on 8765).

The namespaces are private: :func:`private_argv` runs a command under ``unshare`` in a new user, mount,
PID and network namespace (no root needed where unprivileged user namespaces are allowed). This
process then owns everything it starts: when it ends, however it ends, the kernel kills every process
of the PID namespace and the namespaces with their veth pair go with them. Nothing listens on or sends
to an address outside loopback and 198.18.0.0/30, which exist only in these namespaces.

``python -m resight_evals.two_hosts --json`` (run through :func:`private_argv`, as the two-host test
does) starts both hosts, runs ``resight mission run --json`` on the rover and prints one JSON object:
the mission's own output, the link's byte counters and where each host's log is. ``--latency-ms`` adds
latency each way; ``--cut-after S --cut-for D`` cuts the link S seconds after the mission command for D.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import json
import logging
import os
import shutil
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from resight.bus.node import Node
from resight.launcher.profiles import profile_services
from resight.launcher.status import collect
from resight.testing.proxy import Counters, LinkProxy

from resight_evals.landing_live import (
    LiveConfig,
    LiveError,
    Stack,
    _workdir,
    open_node,
    recording,
    stack_env,
)

log = logging.getLogger(__name__)

ROOT = Path(__file__).resolve().parents[3]
DEPLOY_ZENOH = ROOT / "deploy" / "zenoh"
ROVER_IP, GROUND_IP = "198.18.0.1", "198.18.0.2"
ROUTER_PORT = 7447
DASHBOARD_PORT = 8080  # the Foxglove bridge has 8765
PRIVATE_ENV = "RESIGHT_TWO_HOSTS_PRIVATE"  # set inside the namespaces private_argv makes
CLONE_NEWNET = 0x40000000


# --- namespaces ------------------------------------------------------------------------------
def private_argv(argv: list[str]) -> list[str]:
    """``argv`` run as PID 1 of new user, mount, PID and network namespaces (``unshare``); when the
    outer ``unshare`` is killed its child is too, and with it every process inside."""
    return [
        "unshare", "--user", "--map-root-user", "--net", "--mount", "--pid", "--fork", "--mount-proc",
        "--kill-child", "--", "env", f"{PRIVATE_ENV}=1", *argv,
    ]  # fmt: skip


def private_namespaces_available() -> str | None:
    """None when :func:`private_argv` works here, else why not."""
    for tool in ("unshare", "ip", "nsenter"):
        if shutil.which(tool) is None:
            return f"needs {tool} (util-linux / iproute2)"
    probe = "ip link set lo up && unshare --net true && ip link add rs-probe0 type veth peer name rs-probe1"
    p = subprocess.run(private_argv(["sh", "-c", probe]), capture_output=True, text=True, timeout=30)
    if p.returncode != 0:
        return f"user + network namespaces with a veth pair are not available here: {p.stderr.strip()[-300:]}"
    return None


def _ip(*args: str, pid: int | None = None) -> None:
    argv = ["ip", *args] if pid is None else ["nsenter", "-t", str(pid), "-n", "--", "ip", *args]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=10)
    if p.returncode != 0:
        raise LiveError(f"{' '.join(argv)}: {p.stderr.strip()}")


def enter_netns(pid: int) -> None:
    """Move the calling thread into the network namespace of ``pid`` (threads it starts follow)."""
    libc = ctypes.CDLL(None, use_errno=True)
    fd = os.open(f"/proc/{pid}/ns/net", os.O_RDONLY)
    try:
        if libc.setns(fd, CLONE_NEWNET) != 0:
            err = ctypes.get_errno()
            raise OSError(err, f"setns into the network namespace of pid {pid}: {os.strerror(err)}")
    finally:
        os.close(fd)


class GroundNamespace:
    """The ground host's network namespace, held by a sleeping process, joined to ours by a veth pair."""

    def __init__(self) -> None:
        self.holder: subprocess.Popen[bytes] | None = None

    @property
    def pid(self) -> int:
        if self.holder is None:
            raise RuntimeError("the ground namespace is not created")
        return self.holder.pid

    def create(self) -> None:
        if os.environ.get(PRIVATE_ENV) != "1":
            raise LiveError(f"run inside private namespaces ({PRIVATE_ENV}=1; see two_hosts.private_argv)")
        _ip("link", "set", "lo", "up")
        self.holder = subprocess.Popen(
            ["unshare", "--net", "--", "sh", "-c", "ip link set lo up && exec sleep 100000"],
            stdin=subprocess.DEVNULL,
        )
        own = os.readlink("/proc/self/ns/net")
        deadline = time.monotonic() + 10.0
        while True:  # unshare has made the namespace once the holder's link differs from ours
            with contextlib.suppress(OSError):
                if os.readlink(f"/proc/{self.pid}/ns/net") != own:
                    break
            if self.holder.poll() is not None or time.monotonic() > deadline:
                raise LiveError("the ground namespace's holder did not start")
            time.sleep(0.02)
        _ip("link", "add", "rs-rover", "type", "veth", "peer", "name", "rs-ground")
        _ip("link", "set", "rs-ground", "netns", str(self.pid))
        _ip("addr", "add", f"{ROVER_IP}/30", "dev", "rs-rover")
        _ip("link", "set", "rs-rover", "up")
        _ip("addr", "add", f"{GROUND_IP}/30", "dev", "rs-ground", pid=self.pid)
        _ip("link", "set", "rs-ground", "up", pid=self.pid)

    def argv(self, argv: list[str]) -> list[str]:
        """``argv`` run on the ground host (nsenter execs it: the pid is the program's)."""
        return ["nsenter", "-t", str(self.pid), "-n", "--", *argv]

    def close(self) -> None:
        if self.holder is not None and self.holder.poll() is None:
            self.holder.kill()
            self.holder.wait(5.0)


# --- the hosts' processes --------------------------------------------------------------------
class HostProcess(Stack):
    """One launcher (or the simulator) of one host, its output in ``<name>.log``."""

    def __init__(self, workdir: Path, env: dict[str, str], name: str, argv: list[str]) -> None:
        super().__init__(workdir, env)
        self.name, self.argv = name, argv
        self.log_path = workdir / f"{name}.log"

    def start(self) -> None:
        with open(self.log_path, "ab") as out:
            self.proc = subprocess.Popen(
                self.argv, env=self.env, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                start_new_session=True,
            )  # fmt: skip
        log.info("%s started (pid %d), log %s", self.name, self.proc.pid, self.log_path)

    def check(self) -> None:
        if self.proc is not None and self.proc.poll() is not None:
            raise LiveError(f"{self.name} exited with code {self.proc.returncode}:\n{self.tail()}")


def resight_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "resight.cli", *args]


@dataclass
class TwoHosts:
    """Both hosts and the link between them (see the module's docstring); a context manager."""

    workdir: Path
    cfg: LiveConfig = field(default_factory=lambda: LiveConfig(runs=1))
    latency_s: float = 0.0  # added each way from the start
    ground: GroundNamespace = field(default_factory=GroundNamespace)
    link: LinkProxy = field(init=False)
    rover: HostProcess = field(init=False)
    sim: HostProcess = field(init=False)
    ground_stack: HostProcess = field(init=False)
    node: Node | None = None

    def __post_init__(self) -> None:
        self.workdir.mkdir(parents=True, exist_ok=True)
        base = stack_env(self.cfg, self.workdir)
        for k in ("RESIGHT_LAUNCHER_PID", "RESIGHT_BUS_CONNECT", "RESIGHT_BUS_LISTEN", "RESIGHT_ROUTER_LISTEN"):
            base.pop(k, None)
        rover_env = dict(
            base,
            RESIGHT_RUN_DIR=str(self.workdir / "rover" / "run"),
            RESIGHT_DATA_DIR=str(self.workdir / "rover" / "data"),
            RESIGHT_ROUTER_CONFIG_FILE=str(DEPLOY_ZENOH / "rover.json5"),
        )
        sim_env = {k: v for k, v in rover_env.items() if k != "RESIGHT_ROUTER_CONFIG_FILE"}
        ground_env = dict(
            base,
            RESIGHT_RUN_DIR=str(self.workdir / "ground" / "run"),
            RESIGHT_DATA_DIR=str(self.workdir / "ground" / "data"),
            RESIGHT_ROUTER_CONFIG_FILE=str(DEPLOY_ZENOH / "ground.json5"),
            RESIGHT_ROUTER_CONNECT=f"tcp/{ROVER_IP}:{ROUTER_PORT}",
            RESIGHT_DASHBOARD_PORT=str(DASHBOARD_PORT),
        )
        self.link = LinkProxy((ROVER_IP, ROUTER_PORT), ("127.0.0.1", ROUTER_PORT), latency_s=self.latency_s)
        self.rover = HostProcess(self.workdir, rover_env, "rover", resight_argv("up", "--profile", "rover"))
        self.sim = HostProcess(self.workdir, sim_env, "sim", resight_argv("sim", "run"))
        self.ground_stack = HostProcess(self.workdir, ground_env, "ground", [])

    @property
    def services(self) -> list[str]:
        """Every service the two hosts run (the simulator included)."""
        return ["sim"] + [s.name for p in ("rover", "ground") for s in profile_services(p) if s.available()]

    def processes(self) -> list[HostProcess]:
        return [self.rover, self.sim, self.ground_stack]

    def check(self) -> None:
        for p in self.processes():
            p.check()

    def start(self) -> None:
        self.ground.create()
        self.ground_stack.argv = self.ground.argv(resight_argv("up", "--profile", "ground"))
        self.ground_stack.start()  # its router keeps trying the rover until the link is up
        self.rover.start()
        self.node = open_node(self.rover, self.cfg.startup_timeout_s)  # the rover's router is open
        self.link.start()
        self.sim.start()

    def wait_alive(self, timeout_s: float | None = None) -> float:
        """Block until every service of both hosts holds its liveliness token (seen from the rover)."""
        assert self.node is not None
        timeout_s = self.cfg.startup_timeout_s if timeout_s is None else timeout_s
        t0 = time.monotonic()
        missing = set(self.services)
        while missing:
            self.check()
            alive = {s.service for s in collect(self.node, wait_s=0.5).services if s.alive}
            missing = set(self.services) - alive
            if missing and time.monotonic() - t0 > timeout_s:
                raise LiveError(
                    f"services not alive within {timeout_s:.0f} s: {', '.join(sorted(missing))}\n"
                    + "\n".join(f"--- {p.name}\n{p.tail(15)}" for p in self.processes())
                )
            if missing:
                time.sleep(0.5)
        return time.monotonic() - t0

    def stop(self) -> dict[str, int | None]:
        if self.node is not None:
            self.node.close()
            self.node = None
        codes = {p.name: p.stop() for p in (self.sim, self.rover, self.ground_stack)}
        self.link.stop()
        self.ground.close()
        return codes

    def __enter__(self) -> TwoHosts:
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()


# --- the dashboard "open" on the ground ------------------------------------------------------
class DashboardViewer:
    """A websocket client on the ground host connected to the dashboard's ``/ws``, as a browser tab
    is: it reads and counts everything the dashboard sends and shows nothing."""

    def __init__(self, ground_pid: int, port: int = DASHBOARD_PORT, connect_timeout_s: float = 60.0) -> None:
        self.ground_pid, self.port, self.connect_timeout_s = ground_pid, port, connect_timeout_s
        self.lock = threading.Lock()
        self.bytes = self.messages = 0
        self.connected = threading.Event()
        self.error: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="dashboard-viewer", daemon=True)

    def start(self) -> DashboardViewer:
        self._thread.start()
        if not self.connected.wait(self.connect_timeout_s + 5.0):
            raise LiveError(f"no websocket to the ground dashboard within {self.connect_timeout_s:.0f} s: {self.error}")
        return self

    def counts(self) -> tuple[int, int]:
        with self.lock:
            return self.bytes, self.messages

    def _run(self) -> None:
        from websockets.exceptions import ConnectionClosed
        from websockets.sync.client import connect

        enter_netns(self.ground_pid)  # this thread only: the socket is the ground host's
        deadline = time.monotonic() + self.connect_timeout_s
        while not self._stop.is_set():
            try:
                ws = connect(f"ws://127.0.0.1:{self.port}/ws", max_size=None, open_timeout=5.0)
            except (OSError, TimeoutError) as exc:
                self.error = repr(exc)
                if time.monotonic() > deadline:
                    return
                time.sleep(0.5)
                continue
            self.connected.set()
            with ws:
                try:
                    while not self._stop.is_set():
                        with contextlib.suppress(TimeoutError):
                            msg = ws.recv(timeout=0.5)
                            with self.lock:
                                self.bytes += len(msg)
                                self.messages += 1
                except ConnectionClosed as exc:
                    self.error = repr(exc)
            return

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)


def veth_bytes(dev: str = "rs-rover") -> tuple[int, int]:
    """(sent, received) bytes of the rover's end of the veth pair, IP and TCP headers included (the
    kernel's count of the same link the proxy counts above TCP)."""
    p = subprocess.run(["ip", "-j", "-s", "link", "show", "dev", dev], capture_output=True, text=True, timeout=10)
    if p.returncode != 0:
        raise LiveError(f"ip link show {dev}: {p.stderr.strip()}")
    stats = json.loads(p.stdout)[0]["stats64"]
    return int(stats["tx"]["bytes"]), int(stats["rx"]["bytes"])


def link_rates(a: Counters, b: Counters) -> dict[str, float]:
    """Bytes per second each way between two counter readings (up = ground → rover)."""
    dt = b.t - a.t
    return {
        "rover_to_ground_Bps": (b.down_bytes - a.down_bytes) / dt,
        "ground_to_rover_Bps": (b.up_bytes - a.up_bytes) / dt,
        "seconds": dt,
    }


# --- python -m resight_evals.two_hosts: one mission, for the two-host test -------------------
class CutLater:
    """Cut the link ``after_s`` from :meth:`arm` for ``for_s`` seconds (on a timer thread); with
    ``when_logged``, once that text appears in ``log_path`` (e.g. the mission's "the rover drives on")."""

    def __init__(
        self,
        link: LinkProxy,
        after_s: float,
        for_s: float,
        when_logged: str | None = None,
        log_path: Path | None = None,
    ) -> None:
        self.link, self.after_s, self.for_s = link, after_s, for_s
        self.when_logged, self.log_path = when_logged, log_path
        self.cut_at: float | None = None
        self.restored_at: float | None = None
        self._t0 = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="cut-later", daemon=True)

    def arm(self) -> None:
        self._t0 = time.monotonic()
        self._thread.start()

    def _logged(self) -> bool:
        assert self.when_logged is not None and self.log_path is not None
        try:
            return self.when_logged in self.log_path.read_text(errors="replace")
        except OSError:
            return False

    def _run(self) -> None:
        if self.when_logged is not None:
            while not self._logged():
                if self._stop.wait(0.1):
                    return
        if self._stop.wait(self.after_s):
            return
        self.link.cut(True)
        self.cut_at = time.monotonic() - self._t0
        log.info("link cut for %.1f s", self.for_s)
        self._stop.wait(self.for_s)
        self.link.cut(False)
        self.restored_at = time.monotonic() - self._t0
        log.info("link restored")

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.link.cut(False)


def run_mission(
    workdir: Path,
    latency_s: float,
    timeout_s: float,
    cut_after_s: float | None = None,
    cut_for_s: float = 5.0,
    cut_when_logged: str | None = None,
    record: Path | None = None,
) -> dict[str, Any]:
    hosts = TwoHosts(workdir, latency_s=latency_s)
    cut: CutLater | None = None
    with hosts:
        startup_s = hosts.wait_alive()
        c0 = hosts.link.counters()
        # what a diagnosis needs beside the truth: the estimate, the drone, the mission (on the rover host)
        with recording(record, hosts.rover.env):
            if cut_after_s is not None:  # from the mission command (its pre-flight included), or from the log line
                cut = CutLater(hosts.link, cut_after_s, cut_for_s, cut_when_logged, hosts.rover.log_path)
                cut.arm()
            try:
                p = subprocess.run(
                    resight_argv("mission", "run", "--json", "--timeout", str(timeout_s), "--wait-ready", "90"),
                    env=hosts.rover.env, capture_output=True, text=True, timeout=timeout_s + 120,
                )  # fmt: skip
            finally:
                if cut is not None:
                    cut.close()
        c1 = hosts.link.counters()
        hosts.check()
        connections = c1.connections
    codes = hosts.stop()
    try:
        mission = json.loads(p.stdout)
    except json.JSONDecodeError:
        mission = None
    return {
        "mission": mission,
        "mission_rc": p.returncode,
        "mission_stderr": p.stderr[-3000:],
        "startup_s": startup_s,
        "link": {**link_rates(c0, c1), "up_bytes": c1.up_bytes, "down_bytes": c1.down_bytes,
                 "connections": connections},
        "record": None if record is None else str(record),
        "cut": None if cut is None else {"at_s": cut.cut_at, "restored_at_s": cut.restored_at},
        "exit_codes": codes,
        "logs": {p.name: str(p.log_path) for p in hosts.processes()},
        "services": hosts.services,
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m resight_evals.two_hosts", description=__doc__)
    parser.add_argument("--workdir", type=Path, default=None, help="the hosts' folders and logs (default: temporary)")
    parser.add_argument("--latency-ms", type=float, default=0.0, help="added to the link each way")
    parser.add_argument("--timeout", type=float, default=150.0, help="seconds the mission may take")
    parser.add_argument(
        "--cut-after", type=float, default=None, help="cut the link this many s after the mission command"
    )
    parser.add_argument("--cut-for", type=float, default=5.0, help="seconds the cut lasts (default 5)")
    parser.add_argument(
        "--cut-when-logged",
        default=None,
        metavar="TEXT",
        help='count --cut-after from when TEXT appears in the rover host\'s log (e.g. "the rover drives on")',
    )
    parser.add_argument(
        "--record", type=Path, default=None, metavar="MCAP",
        help="record the truth, the tracked pose, drone state and mission status on the rover host",
    )  # fmt: skip
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout (the only output)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s %(name)s: %(message)s")
    try:
        with _workdir(args.workdir) as work:
            out = run_mission(
                work, args.latency_ms / 1000.0, args.timeout, args.cut_after, args.cut_for, args.cut_when_logged,
                None if args.record is None else args.record.resolve(),
            )  # fmt: skip
    except LiveError as exc:
        print(f"two hosts: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
