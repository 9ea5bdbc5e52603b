"""``resight record -o FILE.mcap [KEY_EXPR ...] [--duration S] [--json]``.

Records every message on the given key expressions (default ``resight/**``; heartbeats under
``resight/health/**`` only with ``--with-health``) into FILE.mcap until Ctrl-C, SIGTERM or
``--duration`` seconds. The file is finished (summary, index) on every one of those.
"""

from __future__ import annotations

import argparse

from resight import logs
from resight.bus import keys
from resight.launcher.cli_support import CliError, client_node, client_settings, emit, err
from resight.runtime import install_stop_signals

from resight_recorder.mcap_io import COMPRESSION
from resight_recorder.recorder import Recorder


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-o", "--output", required=True, help="MCAP file to write")
    parser.add_argument("key_exprs", nargs="*", default=[keys.ALL], help=f"key expressions (default {keys.ALL})")
    parser.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    parser.add_argument("--connect", default=None, help="router endpoint (env RESIGHT_BUS_CONNECT)")
    parser.add_argument("--compression", choices=sorted(COMPRESSION), default="lz4")
    parser.add_argument("--queue", type=int, default=4096, help="samples buffered for the writer (default 4096)")
    parser.add_argument("--with-health", action="store_true", help="also record resight/health/** heartbeats")
    parser.add_argument("--no-foxglove", action="store_true", help="skip the Foxglove companion channels")
    parser.add_argument("--json", action="store_true", help="print one JSON summary object")


def run(args: argparse.Namespace) -> int:
    logs.configure("recorder")
    try:
        if args.duration is not None and args.duration <= 0:
            raise CliError(f"--duration must be > 0, got {args.duration:g}")
        if args.queue < 1:
            raise CliError(f"--queue must be >= 1, got {args.queue}")
        settings = client_settings(args.connect)
        stop = install_stop_signals()
        node = client_node(settings)
    except CliError as exc:
        err(f"resight record: {exc}")
        return exc.code
    try:
        recorder = Recorder(
            node,
            args.output,
            args.key_exprs,
            queue=args.queue,
            compression=args.compression,
            with_health=args.with_health,
            foxglove_companions=not args.no_foxglove,
        )
        recorder.start()
        try:
            stop.wait(args.duration)
        finally:
            summary = recorder.stop()
    finally:
        node.close()
    emit(
        summary,
        args.json,
        f"recorded {summary['messages']} messages on {len(summary['topics'])} topics "
        f"({summary['duration_s']:.1f} s, {summary['dropped']} dropped) into {summary['file']}",
    )
    return 0
