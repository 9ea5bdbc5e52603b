"""``resight down``: stop a stack started with ``resight up --detach`` (reads the run dir's pid file)."""

from __future__ import annotations

import argparse
import json
import os
import signal
import time

import psutil

from resight import paths
from resight.launcher.cli_support import err, out
from resight.launcher.cli_up import PID_FILE, read_pid_file


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--timeout", type=float, default=6.0, help="seconds to wait for the stack to stop")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    pid_file = paths.run_dir() / PID_FILE
    info = read_pid_file(pid_file)
    if info is None:
        return _report(args, {"stopped": False, "error": f"no running stack (no live pid file at {pid_file})"}, 1)
    pid = int(str(info["pid"]))
    t0 = time.monotonic()
    try:
        proc = psutil.Process(pid)
        os.kill(pid, signal.SIGTERM)
        proc.wait(timeout=args.timeout)
    except psutil.NoSuchProcess:
        pass
    except psutil.TimeoutExpired:
        return _report(
            args,
            {
                "stopped": False,
                "pid": pid,
                "error": f"launcher pid {pid} still running after {args.timeout:g} s",
            },
            1,
        )
    pid_file.unlink(missing_ok=True)
    return _report(
        args,
        {
            "stopped": True,
            "pid": pid,
            "profile": info.get("profile"),
            "seconds": round(time.monotonic() - t0, 3),
        },
        0,
    )


def _report(args: argparse.Namespace, result: dict[str, object], code: int) -> int:
    if args.json:
        out(json.dumps(result))
    elif result.get("stopped"):
        out(f"stopped the {result.get('profile')} stack (pid {result['pid']}) in {result['seconds']} s")
    else:
        err(f"resight down: {result['error']}")
    return code
