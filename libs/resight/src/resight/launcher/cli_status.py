"""``resight status [--json] [--connect EP] [--wait S] [--drone ID]``: the live services and their message
rates, and whether the stack is ready for a mission: the last line says ``ready for a mission`` or what it
still waits for (``--json``: ``"ready"`` and ``"waiting_for"``, see :mod:`resight.readiness`).

Exit code 1 when nothing answers (no router, or no live service).
"""

from __future__ import annotations

import argparse
import json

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
    parser.add_argument(
        "--wait", type=float, default=1.5, help="seconds to listen for heartbeats (default 1.5)"
    )
    parser.add_argument("--drone", default="0", help="whose mission the readiness line is about (default 0)")
    parser.add_argument("--rover", default="0", help="the rover whose deck it lands on (default 0)")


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
    try:
        status = collect(node, args.wait, args.drone, args.rover)
    finally:
        node.close()
    emit(status.to_json(), args.json, format_table(status))
    return 0 if any(s.alive for s in status.services) else 1
