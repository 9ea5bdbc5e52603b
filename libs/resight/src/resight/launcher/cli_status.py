"""``resight status [--json] [--connect EP] [--wait S]``: the live services and their message rates.

Exit code 1 when nothing answers (no router, or no live service).
"""

from __future__ import annotations

import argparse
import json
import sys

import zenoh
from pydantic import ValidationError

from resight import logs
from resight.bus.node import Node
from resight.launcher.status import collect, format_table
from resight.settings import BusSettings, describe_error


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


def run(args: argparse.Namespace) -> int:
    logs.configure(None, "WARNING")
    overrides: dict[str, object] = {"mode": "client", "connect_timeout_s": max(1.0, min(args.wait, 3.0))}
    if args.connect:
        overrides["connect"] = args.connect
    try:
        settings = BusSettings(**overrides)  # type: ignore[arg-type]
    except ValidationError as exc:
        return _fail(args, describe_error(exc), args.connect or "", 2)
    endpoint = ", ".join(settings.connect)
    try:
        node = Node(settings)
    except zenoh.ZError as exc:
        return _fail(
            args, f"no router answering at {endpoint} (RESIGHT_BUS_CONNECT / --connect): {exc}", endpoint, 1
        )
    try:
        status = collect(node, args.wait)
    finally:
        node.close()
    if args.json:
        _out(json.dumps(status.to_json()))
    else:
        _out(format_table(status))
    return 0 if any(s.alive for s in status.services) else 1


def _fail(args: argparse.Namespace, message: str, endpoint: str, code: int) -> int:
    if args.json:
        _out(json.dumps({"router": endpoint, "error": message, "services": []}))
    else:
        _err(f"resight status: {message}")
    return code


def _out(text: str) -> None:
    sys.stdout.write(text + "\n")
    sys.stdout.flush()


def _err(text: str) -> None:
    sys.stderr.write(text + "\n")
    sys.stderr.flush()
