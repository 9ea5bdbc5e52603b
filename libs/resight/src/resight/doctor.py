"""``resight doctor [--json] [--profile P]``: is this host ready for a deployment on hardware?

Each check says what it found and, when it fails, how to fix it. This module runs the bus's checks
(the router answers; the services this host needs from the other host are alive; the two hosts'
clocks agree, from the services' heartbeats); each device's check lives with the service that owns the
device and is loaded by name, as the ``resight`` command loads its subcommands:

- ``resight_drone_link.doctor``: the Tello answers ``command`` at its configured address and reports
  its SDK version, battery and Wi-Fi signal (``sdk?``, ``battery?``, ``wifi?``);
- ``resight_rover_sensing.doctor``: the rover base sends feedback on its serial port, the RGB-D source
  delivers frames at its rate;
- ``resight_map_store.doctor``: the map store's disk has room.

A provider module offers ``checks(ctx: Context) -> list[Check]``. Which run depends on the profile
(``sim``: all of them, ``rover``: the devices, ``ground``: the map store); a provider that is not
installed on this host is a failed check naming the package. ``--json`` prints
``{"ok": bool, "checks": [{"name", "ok", "detail", "fix"}, ...]}``; the exit code is 0 when every
check passed, 1 otherwise.
"""

from __future__ import annotations

import argparse
import importlib
import json
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import zenoh

from resight import logs
from resight.bus import codec, keys
from resight.bus.node import Node
from resight.launcher.cli_support import CliError, client_node, client_settings, out
from resight.launcher.profiles import PROFILES
from resight.launcher.status import StackStatus, collect
from resight.v1 import health_pb2

# profile -> the device providers it runs
PROVIDERS: dict[str, tuple[str, ...]] = {
    "sim": ("resight_drone_link.doctor", "resight_rover_sensing.doctor", "resight_map_store.doctor"),
    "rover": ("resight_drone_link.doctor", "resight_rover_sensing.doctor"),
    "ground": ("resight_map_store.doctor",),
}
# profile -> the services that must be visible on the bus (on two hosts: the other host's)
EXPECTED: dict[str, tuple[str, ...]] = {
    "sim": PROFILES["sim"],
    "rover": PROFILES["ground"],
    "ground": PROFILES["rover"],
}


@dataclass(frozen=True)
class Check:
    """One thing a deployment needs: ``ok``, what was found (``detail``), what to do (``fix``, empty
    when ``ok``)."""

    name: str
    ok: bool
    detail: str
    fix: str = ""


@dataclass
class Context:
    """What the checks share: the bus (None when no router answers), the services heard on it and
    this command's thresholds."""

    node: Node | None
    status: StackStatus | None
    timeout_s: float = 2.0
    min_free_gb: float = 1.0
    max_clock_offset_ms: float = 20.0
    options: dict[str, Any] = field(default_factory=dict)

    def alive(self, service: str) -> bool:
        return self.status is not None and any(s.service == service and s.alive for s in self.status.services)

    def health(self, service: str) -> health_pb2.ServiceHealth | None:
        """The newest heartbeat of a live ``service`` (its first instance), None when none was heard."""
        if self.status is None:
            return None
        for s in self.status.services:
            if s.service == service and s.health is not None:
                return s.health
        return None


def rate_of(health: health_pb2.ServiceHealth, key_suffix: str, outgoing: bool) -> float | None:
    """The rate (Hz) a heartbeat reports for the key ending in ``key_suffix``, None when it has none."""
    for r in health.rates:
        if r.outgoing == outgoing and r.key.endswith(key_suffix):
            return float(r.rate_hz)
    return None


# --- the bus's checks --------------------------------------------------------------------------------
@dataclass
class _Heard:
    """Per host: the largest (stamp − arrival) of its heartbeats, ns — its clock's offset from ours
    less the smallest delivery delay (a late delivery only makes the difference smaller)."""

    offsets_ns: dict[str, int] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_health(self, sample: zenoh.Sample) -> None:
        arrived = time.time_ns()
        try:
            h = codec.decode(sample.payload.to_bytes(), sample.encoding, health_pb2.ServiceHealth)
        except codec.DecodeError:
            return
        if not h.host or h.header.stamp_ns <= 0:
            return
        d = h.header.stamp_ns - arrived
        with self.lock:
            self.offsets_ns[h.host] = max(d, self.offsets_ns.get(h.host, d))


def listen(node: Node, wait_s: float) -> tuple[StackStatus, dict[str, int]]:
    """The live services (``resight status``'s collection) and each host's clock offset, ns."""
    heard = _Heard()
    sub = node.session.declare_subscriber(node.key(keys.HEALTH_ALL), heard.on_health)
    try:
        status = collect(node, wait_s)
    finally:
        sub.undeclare()  # type: ignore[no-untyped-call]
    with heard.lock:
        return status, dict(heard.offsets_ns)


def check_router(endpoint: str, error: str | None, status: StackStatus | None) -> Check:
    if error is not None or status is None:
        return Check(
            "router",
            False,
            error or f"no router answering at {endpoint}",
            "start the router (resight up, or docker compose up router) or point --connect / "
            "RESIGHT_BUS_CONNECT at it (deploy/zenoh/*.json5: the rover's router connects to the ground's)",
        )
    return Check("router", True, f"{endpoint} answers ({status.routers_reachable} router(s) reachable)")


def check_services(expected: tuple[str, ...], status: StackStatus | None) -> Check:
    if status is None:
        return Check("services", False, "no bus: no service can be seen", "fix the router check first")
    alive = {s.service for s in status.services if s.alive}
    hosts = sorted({s.health.host for s in status.services if s.alive and s.health is not None and s.health.host})
    missing = [s for s in expected if s not in alive]
    if missing:
        return Check(
            "services",
            False,
            f"not visible on the bus: {', '.join(missing)} (alive: {', '.join(sorted(alive)) or 'none'})",
            "start them on their host (resight up --profile <rover|ground>, or docker compose up -d); on two "
            "hosts, check that the routers connect to each other (deploy/zenoh/rover.json5 'connect')",
        )
    return Check("services", True, f"alive: {', '.join(expected)} (hosts: {', '.join(hosts) or 'unknown'})")


def check_clock(offsets_ns: dict[str, int], max_offset_ms: float, here: str) -> Check:
    if not offsets_ns:
        return Check(
            "clock", False, "no heartbeat heard: no other clock to compare with", "fix the services check first"
        )
    parts = [f"{host} {offsets_ns[host] / 1e6:+.1f} ms" for host in sorted(offsets_ns)]
    bad = [h for h in sorted(offsets_ns) if abs(offsets_ns[h]) > max_offset_ms * 1e6]
    detail = f"offset from {here}'s clock: {', '.join(parts)} (within ±{max_offset_ms:g} ms needed)"
    if bad:
        return Check(
            "clock",
            False,
            detail + f"; off: {', '.join(bad)}",
            "synchronise the hosts' clocks (chrony or systemd-timesyncd on both, one serving the other where "
            "there is no internet: `chronyc tracking` shows the offset)",
        )
    return Check("clock", True, detail)


# --- the providers -----------------------------------------------------------------------------------
def provider_checks(module: str, ctx: Context) -> list[Check]:
    """A provider's checks; a provider not installed here is one failed check naming its package."""
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if not (exc.name and module.startswith(exc.name)):
            raise
        package = module.split(".")[0]
        return [
            Check(
                package.removeprefix("resight_"),
                False,
                f"{package} is not installed on this host",
                "run resight doctor on the host that runs it, with its --profile (rover: the devices, ground: "
                "the map store), or install the package",
            )
        ]
    checks: Callable[[Context], list[Check]] = mod.checks
    return checks(ctx)


def run_checks(profile: str, connect: str | None, ctx: Context, wait_s: float) -> list[Check]:
    settings = client_settings(connect, connect_timeout_s=max(1.0, min(wait_s, 3.0)))
    endpoint = ", ".join(settings.connect)
    error: str | None = None
    offsets: dict[str, int] = {}
    try:
        ctx.node = client_node(settings)
    except CliError as exc:
        error = str(exc)
    try:
        if ctx.node is not None:
            ctx.status, offsets = listen(ctx.node, wait_s)
        result = [
            check_router(endpoint, error, ctx.status),
            check_services(ctx.options.get("expect") or EXPECTED[profile], ctx.status),
            check_clock(offsets, ctx.max_clock_offset_ms, socket.gethostname()),
        ]
        for module in PROVIDERS[profile]:
            result.extend(provider_checks(module, ctx))
        return result
    finally:
        if ctx.node is not None:
            ctx.node.close()


def format_checks(checks: list[Check]) -> str:
    lines = []
    for c in checks:
        lines.append(f"{'ok  ' if c.ok else 'FAIL'} {c.name:<14} {c.detail}")
        if not c.ok and c.fix:
            lines.append(f"     {'':<14} fix: {c.fix}")
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--profile",
        choices=sorted(PROVIDERS),
        default="sim",
        help="what this host runs: sim (everything), rover (the devices), ground (the map store)",
    )
    parser.add_argument("--connect", default=None, help="router endpoint (env RESIGHT_BUS_CONNECT)")
    parser.add_argument("--wait", type=float, default=2.0, help="seconds to listen to the bus (default 2)")
    parser.add_argument("--timeout", type=float, default=2.0, help="seconds each device has to answer (default 2)")
    parser.add_argument("--min-free-gb", type=float, default=1.0, help="room the map store needs (default 1 GB)")
    parser.add_argument(
        "--max-clock-offset-ms", type=float, default=20.0, help="largest clock offset between hosts (default 20)"
    )
    parser.add_argument(
        "--expect", default=None, help="comma-separated services that must be visible (default: the profile's)"
    )


def run(args: argparse.Namespace) -> int:
    logs.configure(None, "WARNING")
    for name in ("wait", "timeout", "min_free_gb", "max_clock_offset_ms"):
        if not getattr(args, name) > 0:
            raise SystemExit(f"resight doctor: --{name.replace('_', '-')} must be > 0, got {getattr(args, name)}")
    expect = tuple(s for s in (args.expect or "").split(",") if s)
    ctx = Context(
        None,
        None,
        timeout_s=args.timeout,
        min_free_gb=args.min_free_gb,
        max_clock_offset_ms=args.max_clock_offset_ms,
        options={"expect": expect},
    )
    try:
        checks = run_checks(args.profile, args.connect, ctx, args.wait)
    except CliError as exc:  # a malformed --connect
        raise SystemExit(f"resight doctor: {exc}") from None
    ok = all(c.ok for c in checks)
    if args.json:
        out(json.dumps({"ok": ok, "checks": [asdict(c) for c in checks]}))
    else:
        out(format_checks(checks))
    return 0 if ok else 1
