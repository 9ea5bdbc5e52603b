"""``resight bench imports [--json] [--repeat N]``: what a deployment of one service loads.

Each service's ``service`` module (the dashboard's ``app``) is imported in a fresh interpreter, ``--repeat``
times; the JSON gives per service the median import time (s) and the ``resight_*`` modules the import
loaded (only the service's own package belongs there), and ``python_s``: a bare interpreter's start and
``import json``, the floor every import time includes. Aim (issue 11): every service ≤ 1.5 s.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from typing import Any

SERVICES = (
    "rover_sensing",
    "map_store",
    "renderer",
    "drone_link",
    "tracker",
    "mission",
    "dashboard",
    "foxglove_bridge",
)

PROBE = r"""
import importlib, json, sys, time
t0 = time.perf_counter()
importlib.import_module(sys.argv[1])
dt = time.perf_counter() - t0
print(json.dumps({"seconds": dt, "modules": sorted(m for m in sys.modules if m.startswith("resight"))}))
"""


def module_of(service: str) -> str:
    return f"resight_{service}.app" if service == "dashboard" else f"resight_{service}.service"


def probe(module: str) -> dict[str, Any]:
    out = subprocess.run([sys.executable, "-c", PROBE, module], capture_output=True, text=True, check=True)
    return dict(json.loads(out.stdout))


def measure(repeat: int = 3) -> dict[str, Any]:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import json"], check=True)
    python_s = time.perf_counter() - t0
    services: dict[str, Any] = {}
    for svc in SERVICES:
        runs = [probe(module_of(svc)) for _ in range(max(1, repeat))]
        own = f"resight_{svc}"
        mods = runs[0]["modules"]
        services[svc] = {
            "module": module_of(svc),
            "import_s": statistics.median(r["seconds"] for r in runs),
            "resight_modules": len(mods),
            "foreign_modules": [m for m in mods if m.startswith("resight_") and m.split(".")[0] != own],
        }
    worst = max(v["import_s"] for v in services.values())
    return {"services": services, "max_import_s": worst, "python_s": python_s, "aim_s": 1.5, "repeat": repeat}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--repeat", type=int, default=3, help="imports per service (median)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    out = measure(args.repeat)
    if args.json:
        print(json.dumps(out))
    else:
        for name, v in out["services"].items():
            print(f"{name:<14} {v['import_s']:.2f} s  {v['resight_modules']} resight modules  {v['foreign_modules']}")
    return 0
