"""Lock-step drive in the simulator: wheel odometry with drift vs render-and-compare corrections.

The rover drives a rectangular loop (twice round a 2.8 x 1.4 m rectangle by default, >= 10 m)
open-loop (timed twist commands, so the truth path does not depend on the estimate). The base's
odometers and the camera (5 Hz) go through rover_sensing's pipeline, as the service runs it:
keyframes selected by travelled distance / turned angle on the estimate, each relocalized against
the map store's map built so far and stored when sound, corrections applied by the map store.
Errors of raw odometry and of the corrected estimate against the simulator's truth are taken
at every keyframe (base position in the floor plane, yaw); both trajectories (the base's pose at each
keyframe) also as TUM files with their ATE / RPE by evo (``trajectory``; ``tum_dir`` keeps the files).
"""

from __future__ import annotations

import logging
import math
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from resight.geometry import yaw_of
from resight_rover_sensing.localize import yaw_error_rad

from resight_evals import trajectories

F64 = npt.NDArray[np.float64]

log = logging.getLogger(__name__)


def loop_plan(distance_m: float, speed_mps: float = 0.3, turn_radps: float = 0.6) -> list[tuple[float, float, float]]:
    """(linear m/s, angular rad/s, duration s) segments of rectangle laps totalling >= distance_m."""
    sides = (2.4, 0.7, 2.8, 1.4, 2.8, 0.7)  # from the start, anticlockwise, back along x
    plan: list[tuple[float, float, float]] = []
    done = 0.0
    while done < distance_m:
        for s in sides:
            plan.append((speed_mps, 0.0, s / speed_mps))
            plan.append((0.0, turn_radps, (math.pi / 2) / turn_radps))
            done += s
        plan.append((speed_mps, 0.0, 0.4 / speed_mps))  # close towards the start
        done += 0.4
    return plan


def run(
    seed: int = 0,
    voxel_m: float = 0.01,
    distance_m: float = 12.0,
    *,
    dt_s: float = 0.05,
    kf_distance_m: float = 0.3,
    kf_angle_rad: float = math.radians(12.0),
    tum_dir: Path | None = None,
) -> dict[str, Any]:
    from resight_rover_sensing.pipeline import RoverSetup
    from resight_sim.lockstep import SimConfig, Simulation

    from resight_evals.harness import RoverSide

    sim = Simulation(SimConfig(seed=seed, drones=0))
    rover = sim.rover
    # rover_sensing's own pipeline (keyframing, relocalization, the keyframes it stores) on the
    # simulated odometers and camera; the map is the map store's (what the renderer service holds)
    side = RoverSide(
        sim,
        RoverSetup(rover_id=rover.rover_id, keyframe_distance_m=kf_distance_m, keyframe_angle_rad=kf_angle_rad),
        voxel_m=voxel_m,
    )
    frame_every = max(1, round(0.2 / dt_s))  # the camera at 5 Hz of simulated time
    per: list[dict[str, Any]] = []
    raw_e, raw_y, cor_e, cor_y = [], [], [], []
    stamps: list[float] = []
    poses: dict[str, list[F64]] = {"truth": [], "raw": [], "corrected": []}  # T_world_base at each keyframe
    t_wall = time.perf_counter()
    step = 0
    for lin, ang, dur in loop_plan(distance_m):
        n = max(1, int(round(dur / dt_s)))
        for _ in range(n):
            rover.set_twist(lin, ang)
            sim.step(dt_s)
            step += 1
            side.feedback()
            if step % frame_every:
                continue
            t0 = time.perf_counter()
            out = side.frame()
            dec = out.decision
            if dec is None:
                continue
            ms = (time.perf_counter() - t0) * 1e3
            truth = rover.T_world_base
            odom = rover.odom_T_world_base
            e_raw = float(np.linalg.norm(odom[:2, 3] - truth[:2, 3]))
            e_cor = float(np.linalg.norm(dec.T_world_base[:2, 3] - truth[:2, 3]))
            y_raw = math.degrees(yaw_error_rad(odom, truth))
            y_cor = math.degrees(yaw_error_rad(dec.T_world_base, truth))
            stamps.append(sim.t_s)
            for k, T in (("truth", truth), ("raw", odom), ("corrected", dec.T_world_base)):
                poses[k].append(np.array(T, np.float64))
            raw_e.append(e_raw)
            raw_y.append(y_raw)
            cor_e.append(e_cor)
            cor_y.append(y_cor)
            r = dec.reloc
            per.append(
                {
                    "t_s": round(sim.t_s, 3),
                    "travelled_m": round(rover.distance_m, 3),
                    "truth_xy_yaw": [float(truth[0, 3]), float(truth[1, 3]), math.degrees(yaw_of(truth))],
                    "accepted": bool(r.accepted) if r else None,
                    "reason": r.reason if r else "first keyframe",
                    "inliers": r.inliers if r else 0,
                    "fused": dec.fuse,
                    "raw_m": e_raw,
                    "raw_yaw_deg": y_raw,
                    "corrected_m": e_cor,
                    "corrected_yaw_deg": y_cor,
                    "keyframe_ms": ms,
                }
            )
            log.info(
                "t=%.1f s travelled %.2f m: raw %.3f m / %.2f deg, corrected %.3f m / %.2f deg (%s)",
                sim.t_s,
                rover.distance_m,
                e_raw,
                y_raw,
                e_cor,
                y_cor,
                "accepted" if r and r.accepted else (r.reason if r else "first"),
            )
    pmap = side.pmap
    from resight_evals.relocalization import summarize

    trajectory: dict[str, Any] = {}
    if len(stamps) >= 3:  # the base's trajectories in TUM format, their ATE / RPE by evo
        with tempfile.TemporaryDirectory() as tmp:
            where = tum_dir or Path(tmp)
            where.mkdir(parents=True, exist_ok=True)
            truth_T = np.stack(poses["truth"])
            for k, what in (("raw", "wheel odometry"), ("corrected", "rover_sensing's relocalized pose")):
                trajectory[k] = trajectories.export_run(
                    where, f"rover_{k}", stamps, np.stack(poses[k]), truth_T, what=what
                )

    return {
        "mode": "sim",
        "seed": seed,
        "travelled_m": rover.distance_m,
        "keyframes": len(per),
        "accepted": int(sum(1 for p in per if p["accepted"])),
        "map_surfels": len(pmap),
        "raw": summarize(raw_e, raw_y),
        "corrected": summarize(cor_e, cor_y),
        "trajectory": trajectory,
        "wall_s": time.perf_counter() - t_wall,
        "per_query": per,
    }
