"""``resight replay FILE.mcap [--rate X] [--loop] [--json]``: publish a recording back on the bus.

Original messages (not the derived Foxglove channels) go back on their keys with their encoding and
the original inter-message timing divided by ``--rate`` (0 = as fast as possible).
"""

from __future__ import annotations

import argparse

from mcap.exceptions import McapError
from resight import logs
from resight.launcher.cli_support import CliError, client_node, client_settings, emit, err
from resight.runtime import install_stop_signals

from resight_recorder.replay import Replayer


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="MCAP recording")
    parser.add_argument("--rate", type=float, default=1.0, help="speed factor (default 1; 0 = as fast as possible)")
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
        settings = client_settings(args.connect)
        stop = install_stop_signals()
        node = client_node(settings)
    except CliError as exc:
        err(f"resight replay: {exc}")
        return exc.code
    try:
        replayer = Replayer(node, args.file, rate=args.rate, loop=args.loop)
        if args.start_delay > 0 and stop.wait(args.start_delay):
            return 0
        summary = replayer.run(stop)
    except ValueError as exc:
        err(f"resight replay: {exc}")
        return 2
    except McapError as exc:
        err(f"resight replay: {args.file} is not a readable MCAP file: {exc}")
        return 2
    finally:
        node.close()
    emit(
        summary,
        args.json,
        f"replayed {summary['messages']} messages on {len(summary['topics'])} topics "
        f"in {summary['wall_s']:.1f} s (rate {args.rate:g})",
    )
    return 0
