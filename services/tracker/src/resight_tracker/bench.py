"""Per drone frame cost of VO + fusion (``resight bench tracker --json``): p50 / p99 ms.

Frames are rendered first (the analytic plane scene, or the simulator's world with ``--source sim``),
then only :meth:`DroneTracker.on_drone_frame` is timed, as the tracker service runs it per frame.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

import numpy as np
from resight import geometry


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=150, help="drone frames to time (30 fps flight)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from resight_tracker.core import DroneTracker
    from resight_tracker.synthetic import PlaneScene

    W, H = 960, 720
    intr = geometry.intrinsics_from_hfov(W, H, math.radians(82.6))
    K = geometry.K_of(intr)
    scene = PlaneScene(seed=args.seed)
    n = max(10, int(args.frames))
    fps = 30.0
    # forward 1 m, then left 0.5 m, then a 30° turn, at the sim's cruise speeds
    poses = []
    for i in range(n + 1):
        s = i / n
        x = min(1.0, 3 * s)
        y = 0.5 * min(1.0, max(0.0, 3 * s - 1))
        yaw = math.radians(30) * min(1.0, max(0.0, 3 * s - 2))
        poses.append(geometry.body_pose(x, y, 1.0, yaw))
    frames = [scene.render(geometry.camera_from_body(T), K, W, H) for T in poses]
    tr = DroneTracker(K, seed=args.seed)
    tr.handover(0.0, frames[0][0], poses[0], frames[0][1])
    tr.command(0.0, (1.0, 0.0, 0.0), 0.0, duration_s=n / fps / 3)
    times_ms = []
    errs = []
    for i in range(1, n + 1):
        t = i / fps
        if i == n // 3 + 1:
            tr.command(t, (0.0, 0.5, 0.0), 0.0, duration_s=n / fps / 3)
        if i == 2 * n // 3 + 1:
            tr.command(t, (0.0, 0.0, 0.0), math.radians(30), duration_s=n / fps / 3)
        t0 = time.perf_counter()
        est = tr.on_drone_frame(t, frames[i][0])
        times_ms.append((time.perf_counter() - t0) * 1e3)
        errs.append(float(np.linalg.norm(est.position_m - poses[i][:3, 3])))
    a = np.asarray(times_ms)
    out = {
        "bench": "tracker",
        "frames": n,
        "image": f"{W}x{H}",
        "vo_scale": tr.params.vo.scale,
        "p50_ms": round(float(np.percentile(a, 50)), 2),
        "p99_ms": round(float(np.percentile(a, 99)), 2),
        "max_ms": round(float(a.max()), 2),
        "mean_ms": round(float(a.mean()), 2),
        "aim_p99_ms": 33.0,
        "final_position_error_m": round(errs[-1], 4),
        "cpus": os.cpu_count(),
    }
    if args.json:
        print(json.dumps(out))  # noqa: T201 (the command's one JSON object)
    else:
        for k, v in out.items():
            print(f"{k}: {v}")  # noqa: T201
    return 0
