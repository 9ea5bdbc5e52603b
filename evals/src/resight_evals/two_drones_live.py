"""resight eval landing --live --drones 2: two drones take turns on the rover's deck on the real stack.

Each sequence starts a stack of its own (``resight up --profile sim`` with two simulated Tellos on
127.0.0.1 and 127.0.0.2, drone_link and the tracker for both, the mission service flying both; a fresh
run/data folder, the world of seed ``S + i``: drone 0 seated by hand on the deck, drone 1 at its waiting
place), then flies what ``resight mission run --drones 2`` flies (:func:`resight_mission.cli.two_drones`):
drone 0's mission from the deck, its PARK, drone 1 from its waiting place onto the deck, drone 1's
mission from the deck. A stack per sequence because a world reset puts drone 0 back on the deck, which
the mission service (that never reads the simulator) would not know.

While the drones fly, every service's heartbeat (CPU %, resident MB) is sampled every few seconds: the
means per service are what two video streams and two tracks cost on this machine (load-sensitive: the
CPU is shared with whatever else runs). Output: ``{"runs", "sequences": [{"seed", "drones": [...]}],
"errors_m": [[e0, e1], ...], "both_within_15cm", "cpu_pct": {service: mean}, "rss_mb": {...}}``.
The stack listens on its fixed ports: run it in a private network namespace (``unshare -rn``).
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from resight.bus.node import Node
from resight.launcher.profiles import profile_services
from resight.launcher.status import collect
from resight_mission.cli import Follower, two_drones

from resight_evals.landing_live import LiveConfig, LiveError, Stack, _workdir, open_node, stack_env, wait_alive

log = logging.getLogger(__name__)

DRONE_LINK = (
    '[{"id":"0","host":"127.0.0.1","port":9889,"video_port":11111},'
    '{"id":"1","host":"127.0.0.2","port":9889,"video_port":11112}]'
)


def two_drone_env(seed: int, profile: str, workdir: Path) -> dict[str, str]:
    """The stack's environment: the one-drone live evaluation's, with two drones everywhere."""
    env = stack_env(LiveConfig(seed=seed, profile=profile), workdir)
    env.update(
        {
            "RESIGHT_SIM_DRONES": "2",
            "RESIGHT_DRONE_LINK_DRONES": DRONE_LINK,
            "RESIGHT_TRACKER_DRONE_IDS": '["0","1"]',
            "RESIGHT_MISSION_DRONE_IDS": '["0","1"]',
            "RESIGHT_DASHBOARD_DRONES": '["0","1"]',
        }
    )
    return env


class CpuSampler:
    """Every service's heartbeat CPU % and RSS, every ``period_s``, on its own thread."""

    def __init__(self, node: Node, period_s: float = 5.0) -> None:
        self.node, self.period_s = node, period_s
        self.cpu: dict[str, list[float]] = {}
        self.rss: dict[str, list[float]] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="cpu-sampler", daemon=True)

    def __enter__(self) -> CpuSampler:
        self._thread.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=10.0)

    def _loop(self) -> None:
        while not self._stop.wait(self.period_s):
            for s in collect(self.node, wait_s=1.0).to_json()["services"]:
                if s["alive"] and s["cpu_pct"] is not None:
                    self.cpu.setdefault(s["service"], []).append(float(s["cpu_pct"]))
                    self.rss.setdefault(s["service"], []).append(float(s["rss_mb"] or 0.0))

    def means(self) -> tuple[dict[str, float], dict[str, float]]:
        return (
            {k: round(float(np.mean(v)), 1) for k, v in sorted(self.cpu.items())},
            {k: round(float(np.mean(v)), 0) for k, v in sorted(self.rss.items())},
        )


def one_sequence(seed: int, profile: str, timeout_s: float, workdir: Path) -> dict[str, Any]:
    """A stack of its own, the two-drone sequence on it, the stack stopped; the sequence's row."""
    services = [s.name for s in profile_services("sim") if s.available()]
    stack = Stack(workdir, two_drone_env(seed, profile, workdir))
    node: Node | None = None
    t0 = time.monotonic()
    try:
        stack.start()
        node = open_node(stack, 240.0)
        startup_s = wait_alive(node, stack, services, 240.0)
        f = Follower(node, node.settings.key_prefix)
        args = argparse.Namespace(rover="0", timeout=timeout_s, wait_ready=120.0)
        with CpuSampler(node) as cpu:
            out = two_drones(f, args)
        cpu_pct, rss_mb = cpu.means()
    finally:
        if node is not None:
            node.close()
        rc = stack.stop()
    return {
        "seed": seed,
        **out,
        "cpu_pct": cpu_pct,
        "rss_mb": rss_mb,
        "startup_s": startup_s,
        "wall_s": time.monotonic() - t0,
        "stack_exit_code": rc,
        "stack_log": str(stack.log_path),
    }


def run_two_live(runs: int, seed: int, profile: str, timeout_s: float, workdir: Path | None) -> dict[str, Any]:
    """``runs`` sequences, seeds ``seed .. seed + runs - 1``; the summary."""
    if runs < 1:
        raise ValueError(f"--runs must be >= 1, got {runs}")
    rows: list[dict[str, Any]] = []
    with _workdir(workdir) as work:
        for i in range(runs):
            sub = work / f"seq-{seed + i}"
            sub.mkdir(parents=True, exist_ok=True)
            try:
                rows.append(one_sequence(seed + i, profile, timeout_s, sub))
            except LiveError as exc:
                log.warning("sequence seed %d not flown: %s", seed + i, exc)
                rows.append({"seed": seed + i, "drones": [], "error": str(exc)})
            print(f"two drones (live): sequence {i + 1}/{runs} done", file=sys.stderr)
    errs = [[d["landing_error_m"] for d in r["drones"]] for r in rows]
    both = [
        len(r["drones"]) == 2 and all(d["landed"] and (d["landing_error_m"] or 0.0) <= 0.15 for d in r["drones"])
        for r in rows
    ]
    cpu: dict[str, list[float]] = {}
    for r in rows:
        for k, v in r.get("cpu_pct", {}).items():
            cpu.setdefault(k, []).append(v)
    return {
        "mode": "live",
        "drones": 2,
        "runs": runs,
        "profile": profile,
        "errors_m": errs,
        "both_within_15cm": sum(both) / runs,
        "cpu_pct": {k: round(float(np.mean(v)), 1) for k, v in cpu.items()},
        "sequences": rows,
    }
