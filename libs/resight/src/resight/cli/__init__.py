"""``resight``: the one command-line entry point.

Each subcommand lives in the module that owns it and exposes ``add_arguments(parser)`` and
``run(args) -> int``; this module only dispatches, importing the owner lazily so that a
command's heavy dependencies load only when it runs. Every ``--json`` prints exactly one JSON
object on stdout (logs go to stderr).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from types import ModuleType

# command -> module
COMMANDS: dict[str, tuple[str, str]] = {
    "up": ("resight.launcher.cli_up", "start the stack of a profile (router + services)"),
    "down": ("resight.launcher.cli_down", "stop a stack started in the background"),
    "status": ("resight.launcher.cli_status", "list live services with their message rates"),
    "doctor": ("resight.doctor", "check what a deployment on hardware needs, each with its fix"),
    "record": ("resight_recorder.cli_record", "record bus traffic into an MCAP file"),
    "replay": ("resight_recorder.cli_replay", "publish an MCAP recording back on the bus"),
    "sim": ("resight_sim.cli", "run the simulator or a standalone emulated Tello"),
    "mission": ("resight_mission.cli", "run a mission on the live stack"),
}

# group -> {target -> module}
GROUPS: dict[str, dict[str, str]] = {
    "bench": {
        "bus": "resight.bus.bench",
        "sim": "resight_sim.bench",
        "render": "resight_evals.bench_render",
        "tracker": "resight_tracker.bench",
        "imports": "resight_evals.bench_imports",
        "live": "resight_evals.bench_live",
        "link": "resight_evals.bench_link",
    },
    "eval": {
        "table1-sim": "resight_evals.table1_sim",
        "table1": "resight_evals.table1",
        "relocalization": "resight_evals.relocalization",
        "scene-matching": "resight_evals.scene_matching",
        "landing": "resight_evals.landing",
        "chaos": "resight_evals.chaos",
        "robustness": "resight_evals.robustness",
        "all": "resight_evals.all",
    },
    "calibrate": {
        "camera": "resight.calibration",
    },
}


def _load(module: str, what: str) -> ModuleType:
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name and module.startswith(exc.name):
            raise SystemExit(f"resight: {what} is not available yet ({module} is not installed)") from None
        raise


def _usage() -> str:
    lines = ["usage: resight <command> [args]", "", "commands:"]
    for name, (_, helptext) in COMMANDS.items():
        lines.append(f"  {name:<9} {helptext}")
    for group, targets in GROUPS.items():
        lines.append(f"  {group:<9} {' | '.join(targets)}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(_usage())
        return 0 if args else 2
    cmd, rest = args[0], args[1:]
    if cmd in COMMANDS:
        module = _load(COMMANDS[cmd][0], f"'resight {cmd}'")
        parser = argparse.ArgumentParser(prog=f"resight {cmd}", description=COMMANDS[cmd][1])
        module.add_arguments(parser)
        return int(module.run(parser.parse_args(rest)) or 0)
    if cmd in GROUPS:
        targets = GROUPS[cmd]
        if not rest or rest[0] not in targets:
            print(f"usage: resight {cmd} {{{','.join(targets)}}} [--json]", file=sys.stderr)
            return 2
        module = _load(targets[rest[0]], f"'resight {cmd} {rest[0]}'")
        parser = argparse.ArgumentParser(prog=f"resight {cmd} {rest[0]}", description=module.__doc__)
        module.add_arguments(parser)
        return int(module.run(parser.parse_args(rest[1:])) or 0)
    print(f"resight: unknown command {cmd!r}\n\n{_usage()}", file=sys.stderr)
    return 2
