"""Table I of the paper in the lock-step simulator (``resight eval table1 --runs N --json``).

Each movement starts from a take-off with the rover's 3-D points, through the lock-step mission's
own pipelines: the rover's map (rover_sensing → map store), the pre-flight's hand-over (mission),
the tracker started from it; the drone takes off, performs one action (drone_link's planner), and we
compare, against the simulator's truth, the single action's

- ``raw_pct``: command-only odometry (the action as commanded), and
- ``fused_pct``: the tracker's estimate (VO on the drone's frames + Kalman filter; the rover's
  detection joins when it sees the drone),

each as |error| / |commanded amount| × 100 (distance for translations, angle for rotations),
averaged over the runs. The tracker never reads the truth; only this scorer does.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from resight import geometry
from resight.commands import DIRECTIONS
from resight.v1 import drone_pb2

log = logging.getLogger(__name__)

F64 = npt.NDArray[np.float64]

# (name, paper %, SDK text, body displacement m, yaw rad)
MOVEMENTS: list[tuple[str, float, str, tuple[float, float, float], float]] = [
    ("Move Forward 0.5 meter", 15.2, "forward 50", (0.5, 0.0, 0.0), 0.0),
    ("Move Forward 1 meter", 14.7, "forward 100", (1.0, 0.0, 0.0), 0.0),
    ("Move Backward 0.5 meter", 15.3, "back 50", (-0.5, 0.0, 0.0), 0.0),
    ("Move Backward 1 meter", 13.8, "back 100", (-1.0, 0.0, 0.0), 0.0),
    ("Move Left 0.5 meter", 12.1, "left 50", (0.0, 0.5, 0.0), 0.0),
    ("Move Left 1 meter", 11.3, "left 100", (0.0, 1.0, 0.0), 0.0),
    ("Move Right 0.5 meter", 13.2, "right 50", (0.0, -0.5, 0.0), 0.0),
    ("Move Right 1 meter", 11.3, "right 100", (0.0, -1.0, 0.0), 0.0),
    ("Move Rotate 30 degrees", 9.2, "ccw 30", (0.0, 0.0, 0.0), math.radians(30)),
    ("Move Rotate 45 degrees", 7.9, "ccw 45", (0.0, 0.0, 0.0), math.radians(45)),
    ("Move Rotate 90 degrees", 8.6, "ccw 90", (0.0, 0.0, 0.0), math.radians(90)),
    ("Move Rotate -30 degrees", 8.9, "cw 30", (0.0, 0.0, 0.0), math.radians(-30)),
    ("Move Rotate -45 degrees", 8.4, "cw 45", (0.0, 0.0, 0.0), math.radians(-45)),
    ("Move Rotate -90 degrees", 9.5, "cw 90", (0.0, 0.0, 0.0), math.radians(-90)),
]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", type=int, default=1, help="repetitions of each movement (paper: 5)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-anchor", action="store_true", help="VO without the map-anchored pose")
    parser.add_argument("--fps", type=float, default=10.0, help="drone frames per second fed to the tracker")
    parser.add_argument("--only", default="", help="comma-separated movement indices (0-13) to run")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


@dataclass
class Outcome:
    raw_pct: float
    fused_pct: float
    vo_frames: int
    frames: int


def command_for(text: str, disp: tuple[float, float, float], yaw: float) -> drone_pb2.DroneCommand:
    """The DroneCommand a movement of the table is (drone_link turns it back into ``text``)."""
    D = drone_pb2.DroneCommand
    if yaw:
        return D(request_id=text, kind=D.KIND_ROTATE, angle_rad=yaw)
    word = text.split()[0]
    direction = next(k for k, (w, _u) in DIRECTIONS.items() if w == word)
    return D(
        request_id=text,
        kind=D.KIND_MOVE,
        direction=D.Direction.ValueType(direction),
        distance_m=float(np.linalg.norm(disp)),
    )


def one(index: int, seed: int, fps: float, anchor: bool = True) -> Outcome:
    """One movement: the rover's map, the pre-flight's hand-over, take-off, the movement — the lock-step
    mission's own pipelines (rover_sensing, map store, mission pre-flight, tracker, drone_link) with
    the tracker fed ``fps`` frames per second; scored against the simulator's truth."""
    from resight_evals.harness import LockstepMission, RunConfig

    name, _paper, text, disp, yaw = MOVEMENTS[index]
    m = LockstepMission(RunConfig(seed=seed, dt_s=1.0 / fps, rover_every=max(1, round(fps / 5))))
    m.build_map()
    m._track(0)
    res = m.do_preflight()
    if res is None or not res.ok:
        raise RuntimeError(f"{name}: pre-flight failed: {res.reason if res else 'no video'}")
    for step in range(1, 10):  # the hand-over's render comes back, the track starts
        m.sim.step(m.cfg.dt_s)
        m._track(step)
        if m.tracker.drone(m.drone_id).tracker is not None:
            break
    track = m.tracker.drone(m.drone_id).tracker
    if track is None:
        raise RuntimeError(f"{name}: the tracker did not start from the hand-over")
    track.asynchronous_renders = anchor
    log.info("%s (seed %d): hand-over, %s", name, seed, res.reason)
    D = drone_pb2.DroneCommand
    if m.fly(D(request_id="takeoff", kind=D.KIND_TAKEOFF)) != "ok":
        raise RuntimeError(f"{name}: take-off failed")

    def estimate() -> tuple[F64, float]:
        p = m._pose
        assert p is not None
        return geometry.from_vec3(p.position_m), p.yaw_rad

    T0 = m.sim.drone(m.drone_id).T_world_body.copy()
    est0, yaw_est0 = estimate()
    n0 = len(m.samples)
    reply = m.fly(command_for(text, disp, yaw))
    if reply != "ok":
        raise RuntimeError(f"{name}: the drone answered {reply!r} to {text!r}")
    T1 = m.sim.drone(m.drone_id).T_world_body.copy()
    est1, yaw_est1 = estimate()
    during = m.samples[n0:]
    if yaw == 0.0:
        c, s = math.cos(geometry.yaw_of(T0)), math.sin(geometry.yaw_of(T0))
        d = np.asarray(disp)
        cmd_world = np.array([c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]])
        true_world = T1[:3, 3] - T0[:3, 3]
        amount = float(np.linalg.norm(d))
        raw = float(np.linalg.norm(cmd_world - true_world)) / amount * 100
        fused = float(np.linalg.norm((est1 - est0) - true_world)) / amount * 100
    else:
        true_dyaw = geometry.wrap_angle(geometry.yaw_of(T1) - geometry.yaw_of(T0))
        raw = abs(geometry.wrap_angle(yaw - true_dyaw)) / abs(yaw) * 100
        fused = abs(geometry.wrap_angle((yaw_est1 - yaw_est0) - true_dyaw)) / abs(yaw) * 100
    return Outcome(raw, fused, sum(s.vo_used for s in during), len(during))


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        import resight_sim.lockstep  # noqa: F401
    except ModuleNotFoundError:
        log.error("resight eval table1 needs the simulator's lock-step API (resight_sim.lockstep)")
        return 2
    idx = [int(i) for i in args.only.split(",") if i.strip()] if args.only else list(range(len(MOVEMENTS)))
    t0 = time.monotonic()
    movements = []
    for i in idx:
        name, paper, *_ = MOVEMENTS[i]
        outs = [one(i, args.seed + 1000 * r + i, args.fps, not args.no_anchor) for r in range(args.runs)]
        movements.append(
            {
                "name": name,
                "paper_pct": paper,
                "raw_pct": round(float(np.mean([o.raw_pct for o in outs])), 2),
                "fused_pct": round(float(np.mean([o.fused_pct for o in outs])), 2),
                "fused_max_pct": round(float(np.max([o.fused_pct for o in outs])), 2),
                "vo_frame_ratio": round(float(np.mean([o.vo_frames / max(1, o.frames) for o in outs])), 3),
            }
        )
        log.info("%s: raw %.1f %%, fused %.1f %%", name, movements[-1]["raw_pct"], movements[-1]["fused_pct"])
    out = {
        "movements": movements,
        "runs": args.runs,
        "fps": args.fps,
        "anchor": not args.no_anchor,
        "fused_max_pct": max(float(str(m["fused_pct"])) for m in movements) if movements else None,
        "aim_fused_pct": 3.0,
        "elapsed_s": round(time.monotonic() - t0, 1),
    }
    if args.json:
        print(json.dumps(out))  # noqa: T201 (the command's one JSON object)
    else:
        for m in movements:
            line = f"{m['name']:<26} paper {m['paper_pct']:5.1f} %  raw {m['raw_pct']:5.1f} %"
            line += f"  fused {m['fused_pct']:5.1f} %"
            print(line)  # noqa: T201
    return 0
