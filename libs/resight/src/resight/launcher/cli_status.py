"""``resight status [--json] [--connect EP] [--wait S] [--drone ID] [--until-ready S]``: the live services
and their message rates, and whether the stack is ready for a mission: the last line says ``ready for a
mission`` or what it still waits for (``--json``: ``"ready"`` and ``"waiting_for"``, see
:mod:`resight.readiness`). ``--until-ready S`` listens again until the stack is ready or S seconds passed
(``resight status --until-ready 60 && resight mission run``).

Exit code 1 when nothing answers (no router, or no live service); 3 when ``--until-ready`` ran out with
the stack still not ready.
"""

from __future__ import annotations

import argparse
import json
import time

from resight import logs
from resight.launcher.cli_support import CliError, client_node, client_settings, emit, err, out
from resight.launcher.status import collect, format_table


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--connect",
        default=None,
        help="router endpoint (env RESIGHT_BUS_CONNECT; default tcp/127.0.0.1:7447)",
    )
    parser.add_argument("--wait", type=float, default=1.5, help="seconds to listen for heartbeats (default 1.5)")
    parser.add_argument("--drone", default="0", help="whose mission the readiness line is about (default 0)")
    parser.add_argument("--rover", default="0", help="the rover whose deck it lands on (default 0)")
    parser.add_argument(
        "--until-ready",
        type=float,
        default=0.0,
        metavar="S",
        help="listen again until the stack is ready for a mission or S seconds passed (exit code 3 then)",
    )


def run(args: argparse.Namespace) -> int:
    logs.configure(None, "WARNING")
    try:
        settings = client_settings(args.connect, connect_timeout_s=max(1.0, min(args.wait, 3.0)))
        node = client_node(settings)
    except CliError as exc:
        if args.json:
            out(json.dumps({"router": args.connect or "", "error": str(exc), "services": []}))
        else:
            err(f"resight status: {exc}")
        return exc.code
    if not args.until_ready >= 0:
        node.close()
        err(f"resight status: --until-ready must be >= 0 seconds, got {args.until_ready}")
        return 2
    t0 = time.monotonic()
    try:
        while True:
            status = collect(node, args.wait, args.drone, args.rover)
            if not status.waiting_for or time.monotonic() - t0 >= args.until_ready:
                break
    finally:
        node.close()
    emit(status.to_json(), args.json, format_table(status))
    if not any(s.alive for s in status.services):
        return 1
    return 3 if args.until_ready > 0 and status.waiting_for else 0
