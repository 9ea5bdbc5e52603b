"""resight eval table1-sim: the simulated drone's raw single-action error for the 14 movements of
the paper's Table I, next to the paper's figure.

Error of one action: |flown − commanded| / commanded, where "flown" is the truth displacement from
the hover before the command to the hover after its ``ok``, projected on the commanded direction
(body frame at the start), and for rotations the truth change of yaw. A run is a fresh drone
unit (seed + run: new per-unit biases) that takes off from the rover and performs each of the 14
actions once, in turn, hovering in between; ``raw_pct`` is the mean over runs, in percent.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys

import numpy as np
from resight.geometry import wrap_angle
from resight_sim.drone import TABLE_I_PCT
from resight_sim.lockstep import SimConfig, Simulation
from resight_sim.world import World

log = logging.getLogger(__name__)

# (name in the paper, SDK command word, amount in cm or degrees, paper percent)
MOVEMENTS: list[tuple[str, str, int, float]] = [
    ("Move Forward 0.5 meter", "forward", 50, 15.2),
    ("Move Forward 1 meter", "forward", 100, 14.7),
    ("Move Backward 0.5 meter", "back", 50, 15.3),
    ("Move Backward 1 meter", "back", 100, 13.8),
    ("Move Left 0.5 meter", "left", 50, 12.1),
    ("Move Left 1 meter", "left", 100, 11.3),
    ("Move Right 0.5 meter", "right", 50, 13.2),
    ("Move Right 1 meter", "right", 100, 11.3),
    ("Move Rotate 30 degrees", "ccw", 30, 9.2),
    ("Move Rotate 45 degrees", "ccw", 45, 7.9),
    ("Move Rotate 90 degrees", "ccw", 90, 8.6),
    ("Move Rotate -30 degrees", "cw", 30, 8.9),
    ("Move Rotate -45 degrees", "cw", 45, 8.4),
    ("Move Rotate -90 degrees", "cw", 90, 9.5),
]


def _axis(word: str, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    fwd, left = np.array([c, s, 0.0]), np.array([-s, c, 0.0])
    return {"forward": fwd, "back": -fwd, "left": left, "right": -left}[word]


def action_error(sim: Simulation, drone_id: str, word: str, amount: int, dt_s: float) -> float:
    """Relative error of one action flown in lock-step (see the module docstring)."""
    d = sim.drone(drone_id)
    p0, yaw0 = d.pos.copy(), d.yaw
    reply = sim.drone_run(drone_id, f"{word} {amount}", dt_s=dt_s)
    if reply != "ok":
        raise RuntimeError(f"{word} {amount}: drone answered {reply!r}")
    if word in ("cw", "ccw"):
        turned = wrap_angle(d.yaw - yaw0) * (1.0 if word == "ccw" else -1.0)
        cmd = math.radians(amount)
        return abs(turned - cmd) / cmd
    flown = float((d.pos - p0) @ _axis(word, yaw0))
    cmd_m = amount / 100.0
    return abs(flown - cmd_m) / cmd_m


def evaluate(runs: int, seed: int = 0, dt_s: float = 1 / 30, world: World | None = None) -> dict[str, object]:
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    world = world or World.load(None, seed)
    errors: dict[str, list[float]] = {m[0]: [] for m in MOVEMENTS}
    for r in range(runs):
        sim = Simulation(SimConfig(seed=seed + 1000 + r, drones=1), world=world)
        if sim.drone_run("0", "command", dt_s=dt_s) != "ok" or sim.drone_run("0", "takeoff", dt_s=dt_s) != "ok":
            raise RuntimeError("the drone did not take off")
        for name, word, amount, _ in MOVEMENTS:
            errors[name].append(action_error(sim, "0", word, amount, dt_s))
        sim.drone_run("0", "land", dt_s=dt_s)
    movements = [
        {
            "name": name,
            "paper_pct": paper,
            "raw_pct": round(100.0 * float(np.mean(errors[name])), 2),
            "sd_pct": round(100.0 * float(np.std(errors[name])), 2),
        }
        for name, _, _, paper in MOVEMENTS
    ]
    worst = max(abs(m["raw_pct"] - m["paper_pct"]) for m in movements)  # type: ignore[operator]
    return {
        "runs": runs,
        "seed": seed,
        "movements": movements,
        "max_abs_diff_pp": round(float(worst), 2),
        "metric": "|flown - commanded| / commanded (truth; translation projected on the commanded "
        "direction, rotation = change of yaw), mean over runs",
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", type=int, default=20, help="fresh drone units per movement")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    try:
        result = evaluate(args.runs, args.seed)
    except ValueError as exc:
        print(f"resight eval table1-sim: {exc}", file=sys.stderr)  # noqa: T201 (CLI output)
        return 2
    if args.json:
        print(json.dumps(result))  # noqa: T201 (CLI output)
    else:
        for m in result["movements"]:  # type: ignore[attr-defined]
            print(f"{m['name']:<26} paper {m['paper_pct']:5.1f} %   sim {m['raw_pct']:5.1f} %")  # noqa: T201 (CLI output)
    return 0


assert len(MOVEMENTS) == 14 and all(w in TABLE_I_PCT for _, w, _, _ in MOVEMENTS)
