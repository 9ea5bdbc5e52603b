"""``resight up [--profile sim|rover|ground] [--detach] [--only a,b] [--add NAME[=MODULE]] [--listen EP]``.

``--add sim`` runs the simulator beside a profile without it (``resight up --profile rover --add sim``:
the rover host on the simulator; the simulator and rover_sensing meet in the run folder, where the
simulated base's serial link ``rover-<id>.tty`` lives, which the launcher gives every child).

Foreground: runs the router (a process of its own, :mod:`resight.launcher.router`, supervised like the
services: ``kill -9`` it and another takes over, the services reconnect by themselves) and the profile's
services until Ctrl-C or SIGTERM, then stops them all within 5 s, the router last. ``--detach``: starts
the same thing in the background, writes ``launcher.pid`` and
``launcher.log`` in the run directory and returns; ``resight down`` stops it.

Settings (environment): ``RESIGHT_ROUTER_LISTEN`` or ``RESIGHT_BUS_LISTEN`` (router endpoints, default
``tcp/127.0.0.1:7447``), ``RESIGHT_ROUTER_CONFIG_FILE`` (JSON5 Zenoh config for the router, e.g.
``deploy/zenoh/rover.json5``; children never see it),
``RESIGHT_RUN_DIR`` (default ``~/.cache/resight/run``), ``RESIGHT_DATA_DIR`` (default
``~/.local/share/resight``), ``RESIGHT_INSTANCE`` (the services', default ``0``),
``RESIGHT_LAUNCHER_ID`` (the launcher's own, in ``resight/alive/launcher/<id>``; default
``<hostname>-<first 6 of its router's Zenoh id>``, so every host's launcher is told apart),
``RESIGHT_DASHBOARD_PORT``
(default 8080), ``RESIGHT_FOXGLOVE_PORT`` (the Foxglove WebSocket server's, default 8765: Foxglove's own
default connection), ``RESIGHT_ROUTER_CONNECT`` (other routers to connect to, default none),
``RESIGHT_PROFILE`` (default ``sim``), ``RESIGHT_LAUNCHER_SPARES`` (services that get a standby process,
warmed up and waiting, that takes over at once when the running one dies: ``all`` — the default, every
service but the simulator, and the router —, ``none``, or a comma-separated list (``router`` is one
name); each costs the memory of one more process
of that service), ``RESIGHT_LAUNCHER_SPARE_DELAY_S`` (the stack's age before the first standby starts, and
the wait before a used one is replaced; default 10).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

import psutil
from pydantic import ValidationError

from resight import logs, paths
from resight.launcher.cli_support import err, out
from resight.launcher.profiles import PROFILES, SERVICES, ServiceSpec, profile_services
from resight.launcher.supervisor import ROUTER, Launcher
from resight.runtime import install_stop_signals
from resight.settings import DEFAULT_ROUTER, BusSettings, check_endpoint, describe_error

log = logging.getLogger(__name__)

PID_FILE = "launcher.pid"
LOG_FILE = "launcher.log"
DEFAULT_DASHBOARD_PORT = 8080
# Foxglove's "Open connection" dialog offers ws://localhost:8765: the live bridge takes it
DEFAULT_FOXGLOVE_PORT = 8765


class SetupError(Exception):
    """Bad settings: the message names the setting."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--profile",
        default=os.environ.get("RESIGHT_PROFILE", "sim"),
        help=f"which services to run: {', '.join(PROFILES)} (env RESIGHT_PROFILE; default sim)",
    )
    parser.add_argument("--only", default="", help="comma-separated subset of the profile's services")
    parser.add_argument(
        "--router-only",
        action="store_true",
        help="run the router alone (services started elsewhere, e.g. systemd)",
    )
    parser.add_argument(
        "--listen",
        action="append",
        default=None,
        help="router endpoint to listen on (repeatable; env RESIGHT_BUS_LISTEN; default tcp/127.0.0.1:7447)",
    )
    parser.add_argument(
        "--connect",
        action="append",
        default=None,
        help="another router to connect to (repeatable; env RESIGHT_ROUTER_CONNECT, comma separated; "
        "multi-machine set-ups, e.g. a ground station connecting to the rover)",
    )
    parser.add_argument(
        "--add",
        action="append",
        default=[],
        metavar="NAME[=MODULE]",
        help="also run a known service beside the profile (e.g. --add sim: the simulator beside the rover "
        "profile) or `python -m MODULE` as service NAME (repeatable; --only may name it)",
    )
    parser.add_argument("--detach", action="store_true", help="run in the background (stop with resight down)")
    parser.add_argument("--pid-file", default=None, help=argparse.SUPPRESS)


def _port(name: str, default: int) -> int:
    text = os.environ.get(name, str(default))
    try:
        port = int(text)
    except ValueError:
        raise SetupError(f"{name}: not a port number: {text!r}") from None
    if not 0 < port < 65536:
        raise SetupError(f"{name}: out of range: {port}")
    return port


def dashboard_port() -> int:
    return _port("RESIGHT_DASHBOARD_PORT", DEFAULT_DASHBOARD_PORT)


def foxglove_port() -> int:
    return _port("RESIGHT_FOXGLOVE_PORT", DEFAULT_FOXGLOVE_PORT)


def launcher_id_setting() -> str | None:
    """``RESIGHT_LAUNCHER_ID`` (None: unset, the launcher names itself ``<hostname>-<zid>``)."""
    text = os.environ.get("RESIGHT_LAUNCHER_ID", "").strip()
    if not text:
        return None
    if any(c in text for c in "/*$?#") or any(c.isspace() for c in text):
        raise SetupError(f"RESIGHT_LAUNCHER_ID: {text!r} is not one key chunk (no '/', '*', '$', '?', '#', spaces)")
    return text


def dashboard_line(specs: list[ServiceSpec], port: int) -> str | None:
    """The line telling the operator where the dashboard is, when the dashboard is started."""
    if any(s.name == "dashboard" for s in specs):
        return f"dashboard: http://127.0.0.1:{port}/"
    return None


def foxglove_line(specs: list[ServiceSpec], port: int) -> str | None:
    """The line telling the operator where Foxglove connects, when the Foxglove bridge is started."""
    if any(s.name == "foxglove_bridge" for s in specs):
        return f"foxglove: ws://127.0.0.1:{port}"
    return None


def parse_added(items: list[str]) -> list[ServiceSpec]:
    """``--add`` items as service specs: a known service's name (``sim``: the simulator beside the
    ``rover`` profile) or ``NAME=MODULE``."""
    specs = []
    for item in items:
        name, sep, module = item.partition("=")
        name, module = name.strip(), module.strip()
        if not sep and name in SERVICES:
            specs.append(SERVICES[name])
            continue
        if not sep or not name or not module or not all(p.isidentifier() for p in module.split(".")):
            raise SetupError(
                f"--add: expected a known service ({', '.join(SERVICES)}) or NAME=MODULE "
                f"(e.g. echo=resight.testing.echo_service), got {item!r}"
            )
        if name in SERVICES:
            raise SetupError(f"--add: {name!r} is already a known service (give its name alone: --add {name})")
        specs.append(ServiceSpec(name, module))
    return specs


def select_services(profile: str, only: str, added: list[ServiceSpec] | None = None) -> list[ServiceSpec]:
    try:
        specs = profile_services(profile)
    except ValueError as exc:
        raise SetupError(f"--profile / RESIGHT_PROFILE: {exc}") from None
    specs += [a for a in added or [] if a not in specs]  # --add of a service the profile has: once
    if only:
        wanted = [w.strip() for w in only.split(",") if w.strip()]
        extra = {s.name for s in added or []}
        unknown = [w for w in wanted if w not in SERVICES and w not in extra]
        if unknown:
            raise SetupError(f"--only: unknown service(s) {', '.join(unknown)} (known: {', '.join(SERVICES)})")
        outside = [w for w in wanted if w not in PROFILES[profile] and w not in extra]
        if outside:
            raise SetupError(f"--only: {', '.join(outside)} not in profile {profile!r}")
        specs = [s for s in specs if s.name in wanted]
    return specs


def _env_list(name: str) -> list[str]:
    return [e.strip() for e in os.environ.get(name, "").split(",") if e.strip()]


def router_settings(listen: list[str] | None, connect: list[str] | None) -> BusSettings:
    """The launcher's router settings.

    Router-only variables come first so that one environment file can serve the router and the
    services of a machine: listen = ``--listen`` > ``RESIGHT_ROUTER_LISTEN`` > ``RESIGHT_BUS_LISTEN``
    > the config file's > ``tcp/127.0.0.1:7447``; connect = ``--connect`` > ``RESIGHT_ROUTER_CONNECT``
    > the config file's > none; config file = ``RESIGHT_ROUTER_CONFIG_FILE`` > ``RESIGHT_BUS_CONFIG_FILE``.
    """
    try:
        base = BusSettings()
    except ValidationError as exc:
        raise SetupError(describe_error(exc)) from None
    config_file = base.config_file
    router_file = os.environ.get("RESIGHT_ROUTER_CONFIG_FILE", "").strip()
    if router_file:
        config_file = Path(router_file)
        if not config_file.is_file():
            raise SetupError(f"RESIGHT_ROUTER_CONFIG_FILE: no such file {router_file!r}")
    kwargs: dict[str, object] = {
        "mode": "router",
        "config_file": config_file,
        "shared_memory": base.shared_memory,
        "key_prefix": base.key_prefix,
        "block_close_s": base.block_close_s,
    }
    try:
        if listen:
            kwargs["listen"] = [check_endpoint(e, "--listen") for e in listen]
        elif _env_list("RESIGHT_ROUTER_LISTEN"):
            kwargs["listen"] = [check_endpoint(e, "RESIGHT_ROUTER_LISTEN") for e in _env_list("RESIGHT_ROUTER_LISTEN")]
        elif "listen" in base.model_fields_set and base.listen:
            kwargs["listen"] = base.listen
        elif config_file is None:
            kwargs["listen"] = [DEFAULT_ROUTER]
        if connect:
            kwargs["connect"] = [check_endpoint(e, "--connect") for e in connect]
        elif _env_list("RESIGHT_ROUTER_CONNECT"):
            kwargs["connect"] = [
                check_endpoint(e, "RESIGHT_ROUTER_CONNECT") for e in _env_list("RESIGHT_ROUTER_CONNECT")
            ]
        elif config_file is None:
            kwargs["connect"] = []
    except ValueError as exc:
        raise SetupError(str(exc)) from None
    return BusSettings(**kwargs)  # type: ignore[arg-type]


def spares_setting(names: list[str]) -> tuple[list[str], float]:
    """``RESIGHT_LAUNCHER_SPARES`` against the services this launcher runs, and the standby delay."""
    raw = os.environ.get("RESIGHT_LAUNCHER_SPARES", "all").strip().lower()
    if raw in ("", "all"):
        spares = [n for n in names if n != "sim"]  # the simulator is the world: a new one is a new world
    elif raw == "none":
        spares = []
    else:
        spares = [n.strip() for n in raw.split(",") if n.strip()]
        unknown = sorted(set(spares) - set(names))
        if unknown:
            raise SetupError(
                f"RESIGHT_LAUNCHER_SPARES: {', '.join(unknown)} not in this stack ({', '.join(names)}); or all / none"
            )
    text = os.environ.get("RESIGHT_LAUNCHER_SPARE_DELAY_S", "10")
    try:
        delay = float(text)
    except ValueError:
        raise SetupError(f"RESIGHT_LAUNCHER_SPARE_DELAY_S: not a number of seconds: {text!r}") from None
    if not delay >= 0:
        raise SetupError(f"RESIGHT_LAUNCHER_SPARE_DELAY_S must be >= 0, got {text!r}")
    return spares, delay


def run(args: argparse.Namespace) -> int:
    try:
        specs = select_services(args.profile, args.only, parse_added(args.add))
        if args.router_only:
            specs = []
        bus = router_settings(args.listen, args.connect)
        port = dashboard_port()
        fox_port = foxglove_port()
        launcher_id = launcher_id_setting()
    except SetupError as exc:
        err(f"resight up: {exc}")
        return 2
    if args.detach:
        return _detach(args)
    logs.configure("launcher")
    available = [s for s in specs if s.available()]
    missing = [s.name for s in specs if s not in available]
    if missing:
        log.info("not installed yet, skipped: %s", ", ".join(missing))
    if not available and not args.router_only:
        log.warning("profile %s has no installed service yet; running the router alone", args.profile)
    try:
        spares, spare_delay_s = spares_setting([ROUTER, *(s.name for s in available)])
    except SetupError as exc:
        err(f"resight up: {exc}")
        return 2
    try:
        launcher = Launcher(
            available,
            bus,
            run_dir=paths.run_dir(),
            data_dir=paths.data_dir(),
            instance=os.environ.get("RESIGHT_INSTANCE", "0"),
            launcher_id=launcher_id,
            spares=spares,
            spare_delay_s=spare_delay_s,
        )
    except ValueError as exc:
        err(f"resight up: {exc}")
        return 2
    stop = install_stop_signals()
    try:
        launcher.start()
    except RuntimeError as exc:
        err(f"resight up: {exc}")
        launcher.stop()
        return 2
    pid_file = Path(args.pid_file) if args.pid_file else None
    if pid_file is not None:
        _write_pid_file(pid_file, args.profile, bus)
    launcher.emit(f"router: {launcher.router_endpoint}")
    for line in (dashboard_line(available, port), foxglove_line(available, fox_port)):
        if line is not None:
            launcher.emit(line)
    try:
        launcher.wait(stop)
    finally:
        launcher.stop()
        if pid_file is not None:
            pid_file.unlink(missing_ok=True)
    return 0


def _write_pid_file(path: Path, profile: str, bus: BusSettings) -> None:
    me = psutil.Process()
    info = {"pid": me.pid, "create_time": me.create_time(), "profile": profile, "listen": bus.listen}
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(info))
    tmp.replace(path)


def _detach(args: argparse.Namespace) -> int:
    run_dir = paths.run_dir()
    pid_file, log_file = run_dir / PID_FILE, run_dir / LOG_FILE
    existing = read_pid_file(pid_file)
    if existing is not None:
        err(f"resight up: a stack is already running (pid {existing['pid']}); stop it with resight down")
        return 1
    argv = [
        sys.executable,
        "-m",
        "resight.launcher.cli_up",
        "--profile",
        args.profile,
        "--pid-file",
        str(pid_file),
    ]
    if args.only:
        argv += ["--only", args.only]
    if args.router_only:
        argv += ["--router-only"]
    for item in args.add:
        argv += ["--add", item]
    for ep in args.listen or []:
        argv += ["--listen", ep]
    for ep in args.connect or []:
        argv += ["--connect", ep]
    with open(log_file, "ab") as log_out:
        proc = subprocess.Popen(
            argv, stdin=subprocess.DEVNULL, stdout=log_out, stderr=subprocess.STDOUT, start_new_session=True
        )
    deadline = time.monotonic() + 15.0
    while time.monotonic() < deadline:
        if read_pid_file(pid_file) is not None:
            out(f"resight: stack started in the background (pid {proc.pid}); log {log_file}; stop with: resight down")
            return 0
        if proc.poll() is not None:
            err(f"resight up: the background launcher exited with code {proc.returncode}; see {log_file}")
            return 1
        time.sleep(0.05)
    err(f"resight up: the background launcher did not come up within 15 s; see {log_file}")
    return 1


def read_pid_file(path: Path) -> dict[str, object] | None:
    """The pid file's content if it names a running launcher; removes a stale one."""
    try:
        info = json.loads(path.read_text())
        pid, created = int(info["pid"]), float(info["create_time"])
    except FileNotFoundError:
        return None
    except (ValueError, KeyError, TypeError, json.JSONDecodeError):
        log.warning("ignoring an unreadable pid file %s", path)
        path.unlink(missing_ok=True)
        return None
    try:
        if abs(psutil.Process(pid).create_time() - created) < 1.0:
            return dict(info)
    except psutil.Error:
        pass
    path.unlink(missing_ok=True)  # stale: that launcher is gone (or the pid was reused)
    return None


def main() -> int:
    parser = argparse.ArgumentParser(prog="resight up")
    add_arguments(parser)
    return run(parser.parse_args())


if __name__ == "__main__":
    sys.exit(main())
