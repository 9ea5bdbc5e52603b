"""``resight replay FILE.mcap [--rate X] [--loop] [--json]``: publish a recording back on the bus.

Original messages (not the derived Foxglove channels) go back on their keys with their encoding and
the original inter-message timing divided by ``--rate`` (0 = as fast as possible).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading

import zenoh
from mcap.exceptions import McapError
from pydantic import ValidationError
from resight import logs
from resight.bus.node import Node
from resight.runtime import install_stop_signals
from resight.settings import BusSettings, describe_error

from resight_recorder.replay import Replayer


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="MCAP recording")
    parser.add_argument(
        "--rate", type=float, default=1.0, help="speed factor (default 1; 0 = as fast as possible)"
    )
    parser.add_argument("--loop", action="store_true", help="start again at the end until Ctrl-C")
    parser.add_argument("--connect", default=None, help="router endpoint (env RESIGHT_BUS_CONNECT)")
    parser.add_argument(
        "--start-delay",
        type=float,
        default=0.3,
        help="seconds to wait after connecting so subscribers are known (default 0.3)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON summary object")


def run(args: argparse.Namespace) -> int:
    logs.configure("replay")
    try:
        bus = BusSettings(**({"connect": args.connect} if args.connect else {}))
    except ValidationError as exc:
        return _err(f"resight replay: {describe_error(exc)}")
    stop = install_stop_signals()
    try:
        node = Node(bus)
    except zenoh.ZError as exc:
        return _err(f"resight replay: no router at {', '.join(bus.connect)} (RESIGHT_BUS_CONNECT): {exc}")
    try:
        try:
            replayer = Replayer(node, args.file, rate=args.rate, loop=args.loop)
        except ValueError as exc:
            return _err(f"resight replay: {exc}")
        if args.start_delay > 0 and stop.wait(args.start_delay):
            return 0
        try:
            summary = replayer.run(stop if isinstance(stop, threading.Event) else None)
        except McapError as exc:
            return _err(f"resight replay: {args.file} is not a readable MCAP file: {exc}")
    finally:
        node.close()
    if args.json:
        sys.stdout.write(json.dumps(summary) + "\n")
    else:
        sys.stdout.write(
            f"replayed {summary['messages']} messages on {len(summary['topics'])} topics "
            f"in {summary['wall_s']:.1f} s (rate {args.rate:g})\n"
        )
    return 0


def _err(text: str) -> int:
    sys.stderr.write(text + "\n")
    return 2
