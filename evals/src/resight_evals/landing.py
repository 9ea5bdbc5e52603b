"""resight eval landing: the paper's take-off, flight and landing test (IV.C, Fig. 12), N seeded runs.

Each run: the rover reconstructs the room, the drone's seat is found by scene matching (IV.A),
the drone takes off, leaves the rover (ToF: deck → floor), takes a scene, comes back in front of
the rover, flies over the deck (ToF jump) and lands. The landing error is the horizontal distance
from the drone's centre to the deck's centre, from the simulator's truth; a drone whose footprint
overlaps a guard counts as 0.15 m (the paper's rule), one off the deck is a failure.
Paper: 13.2 cm mean, σ 5.1 cm over 10 runs.

``--live`` flies the same seeds on the real multi-process stack instead, each run from a world reset
over the bus (:mod:`resight_evals.landing_live`): the same keys plus ``durations_s`` and ``mode: "live"``.

``--back-to-back`` flies the runs one after another in one world of ``--seed`` with one map and no reset: the
first mission from the seat the drone was put on by hand, each next one from wherever the last one landed it
(lock-step or ``--live``); each row adds the pre-flight's 3-D points and where the drone sat before it started.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from tqdm import tqdm

if TYPE_CHECKING:
    from resight_evals.harness import LockstepMission


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", type=int, default=10, help="number of seeded runs (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="first seed")
    parser.add_argument(
        "--profile",
        default="short",
        choices=("short", "poster", "none"),
        help="exploration between take-off and return (default: short)",
    )
    parser.add_argument("--jobs", type=int, default=1, help="runs in parallel processes")
    parser.add_argument(
        "--rover-drive",
        type=float,
        default=0.0,
        metavar="M",
        help="the rover drives on this far (m) while the drone is away (III.C); default 0: it waits",
    )
    parser.add_argument(
        "--drones",
        type=int,
        default=1,
        choices=(1, 2),
        help="2: two drones take turns on the rover (lock-step: harness.run_two_drones; "
        "--live: resight_evals.two_drones_live, a stack per sequence)",
    )
    parser.add_argument(
        "--live",
        action="store_true",
        help="fly the runs on the real multi-process stack (resight up --profile sim), each from a world "
        "reset over the bus (see resight_evals.landing_live)",
    )
    parser.add_argument("--timeout", type=float, default=300.0, help="--live: seconds a mission may take (default 300)")
    parser.add_argument(
        "--live-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="--live: keep the stack's run and data folders and its log (stack.log) here (default: a temporary folder)",
    )
    parser.add_argument(
        "--back-to-back",
        action="store_true",
        help="fly the runs one after another in one world (--seed) and one map, no reset: each mission from "
        "where the last one landed the drone",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def one_run(seed: int, profile: str, rover_drive_m: float = 0.0) -> dict[str, Any]:
    from resight_mission.machine import mission_config

    from resight_evals.harness import LockstepMission, RunConfig

    m = LockstepMission(
        RunConfig(seed=seed, profile=profile, mission=mission_config(profile, rover_drive_m=rover_drive_m))
    )
    return _fly(m, seed)


def _fly(m: LockstepMission, seed: int) -> dict[str, Any]:
    """One mission of ``m`` from where its drone is now, as a row."""
    from resight import geometry, vehicles

    start = m.sim.rover.T_world_base[:3, 3].copy()
    T_deck = m.sim.rover.T_world_base @ vehicles.T_base_deck()
    sits = geometry.inv_T(T_deck) @ np.append(m.sim.drone(m.drone_id).T_world_body[:3, 3], 1.0)
    r = m.run()
    err = [float(np.linalg.norm(s.est_m - s.truth_m)) for s in r.samples]
    pf = r.preflight
    return {
        "seed": seed,
        "landed": bool(r.landed),
        "landing_error_m": None if math.isnan(r.landing_error_m) else r.landing_error_m,
        "on_guard": bool(r.on_guard),
        "missed": bool(r.missed),
        "offset_m": list(r.landing_offset_m),
        "sim_s": r.duration_s,
        "wall_s": r.wall_s,
        "final_state": r.states[-1]["to"] if r.states else "IDLE",
        "track_err_mean_m": float(np.mean(err)) if err else None,
        "track_err_max_m": float(np.max(err)) if err else None,
        "refused": r.refused,
        "rover_moved_m": float(np.linalg.norm(m.sim.rover.T_world_base[:3, 3] - start)),
        "start_in_deck_m": [float(sits[0]), float(sits[1])],  # where the drone sat before the start (truth)
        "preflight_ok": bool(pf is not None and pf.ok),
        "preflight_points": int(pf.points_world.shape[0]) if pf is not None else None,
        "preflight_inliers": int(pf.inliers) if pf is not None else None,
        "seat_error_m": None if math.isnan(r.seat_error_m) else r.seat_error_m,
    }


def run_back_to_back(runs: int, seed: int, profile: str, rover_drive_m: float = 0.0) -> dict[str, Any]:
    """``runs`` missions one after another in one lock-step world and map, no reset between them."""
    from resight_mission.machine import mission_config

    from resight_evals.harness import LockstepMission, RunConfig

    m = LockstepMission(
        RunConfig(seed=seed, profile=profile, mission=mission_config(profile, rover_drive_m=rover_drive_m))
    )
    rows = []
    for _ in tqdm(range(runs), desc="landing (back to back)", unit="mission", file=sys.stderr):
        rows.append(_fly(m, seed))
    out = summarise(rows)
    out.update(back_to_back=True, preflight_points=[r["preflight_points"] for r in rows])
    return out


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [r for r in rows if r["landed"] and not r["missed"]]
    errs = [r["landing_error_m"] for r in ok]
    return {
        "runs": len(rows),
        "errors_m": errs,
        "mean_m": float(np.mean(errs)) if errs else None,
        "std_m": float(np.std(errs)) if errs else None,
        "max_m": float(np.max(errs)) if errs else None,
        "success_rate": len(ok) / len(rows) if rows else 0.0,
        "within_15cm": sum(e <= 0.15 for e in errs) / len(rows) if rows else 0.0,
        "on_guard": sum(bool(r["on_guard"]) for r in rows),
        "paper": {"mean_m": 0.132, "std_m": 0.051, "runs": 10},
        "per_run": rows,
    }


def run_all(runs: int, seed: int, profile: str, jobs: int, rover_drive_m: float = 0.0) -> dict[str, Any]:
    seeds = [seed + i for i in range(runs)]
    rows: list[dict[str, Any]] = []
    bar = tqdm(total=runs, desc="landing", unit="run", file=sys.stderr)
    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            for row in pool.map(one_run, seeds, [profile] * runs, [rover_drive_m] * runs):
                rows.append(row)
                bar.update(1)
    else:
        for s in seeds:
            rows.append(one_run(s, profile, rover_drive_m))
            bar.update(1)
    bar.close()
    return summarise(rows)


def run_two(runs: int, seed: int, profile: str) -> dict[str, Any]:
    from resight_evals.harness import run_two_drones

    rows = [run_two_drones(seed + i, profile) for i in tqdm(range(runs), desc="two drones", file=sys.stderr)]
    errs = [float(e) for r in rows for e in r["errors_m"]]  # type: ignore[attr-defined]
    return {
        "runs": runs,
        "drones": 2,
        "errors_m": errs,  # every landing after a mission from the deck (drone 0, then drone 1)
        "mean_m": float(np.mean(errs)) if errs else None,
        "max_m": float(np.max(errs)) if errs else None,
        "both_within_15cm": sum(bool(r["both_within_15cm"]) for r in rows) / runs if runs else 0.0,
        "per_run": rows,
    }


def run(args: argparse.Namespace) -> int:
    if args.back_to_back and args.drones == 2:
        raise SystemExit("resight eval landing --back-to-back: one drone only")
    if args.live and args.drones == 2:
        from resight_evals.landing_live import LiveError
        from resight_evals.two_drones_live import run_two_live

        try:
            live2 = run_two_live(args.runs, args.seed, args.profile, args.timeout, args.live_dir)
        except (LiveError, ValueError) as exc:
            print(f"resight eval landing --live --drones 2: {exc}", file=sys.stderr)
            return 1
        print(
            json.dumps(live2, default=str)
            if args.json
            else f"{live2['runs']} sequences: both drones within 15 cm in {live2['both_within_15cm'] * 100:.0f} %, "
            f"errors {live2['errors_m']}, CPU % {live2['cpu_pct']}"
        )
        return 0
    if args.drones == 2:
        two = run_two(args.runs, args.seed, args.profile)
        print(
            json.dumps(two, default=str)
            if args.json
            else f"{two['runs']} runs: both drones within 15 cm in {two['both_within_15cm'] * 100:.0f} %"
        )
        return 0
    if args.live:
        from resight_evals.landing_live import LiveConfig, LiveError, run_live

        if args.rover_drive or args.jobs != 1:
            raise SystemExit("resight eval landing --live: --rover-drive and --jobs are lock-step options")
        cfg = LiveConfig(
            runs=args.runs,
            seed=args.seed,
            profile=args.profile,
            mission_timeout_s=args.timeout,
            workdir=args.live_dir,
            back_to_back=args.back_to_back,
        )
        try:
            out = run_live(cfg)
        except (LiveError, ValueError) as exc:
            print(f"resight eval landing --live: {exc}", file=sys.stderr)
            return 1
    elif args.back_to_back:
        if args.jobs != 1:
            raise SystemExit("resight eval landing --back-to-back: one mission after another (no --jobs)")
        out = run_back_to_back(args.runs, args.seed, args.profile, args.rover_drive)
    else:
        out = run_all(args.runs, args.seed, args.profile, args.jobs, args.rover_drive)
    if args.json:
        print(json.dumps(out))
    else:

        def cm(v: float | None) -> str:
            return "-" if v is None else f"{v * 100:.1f} cm"

        print(
            f"{out['runs']} runs: success {out['success_rate'] * 100:.0f} %, mean {cm(out['mean_m'])}, "
            f"σ {cm(out['std_m'])}, max {cm(out['max_m'])} (paper: 13.2 cm, σ 5.1 cm)"
        )
    return 0
