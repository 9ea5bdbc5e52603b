"""Render-and-compare relocalization against ground truth (paper Fig. 5).

Without ``--sequence``: the rover drives a loop of >= 10 m in the simulator (lock-step) with
wheel-odometry drift; raw odometry and the relocalized pose are compared with the truth.
With ``--sequence TUM_DIR`` (a TUM folder with groundtruth.txt): for each frame in turn the map is
built from the other frames, the frame's true pose is perturbed by a seeded 10 cm / 5 deg and
relocalized. JSON: ``{"raw": {"rms_m", "final_m", "rms_yaw_deg"}, "corrected": {...}, "per_query": [...]}``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from resight.geometry import make_T
from resight.relocalize import F64, Relocalizer, pose_delta
from resight.render import PointMap, View, render
from resight_rover_sensing.tum import TumFolder

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.add_argument("--sequence", default=None, help="TUM RGB-D folder with groundtruth.txt")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--voxel-m", type=float, default=0.01)
    parser.add_argument("--offset-m", type=float, default=0.10, help="TUM mode: perturbation of each query")
    parser.add_argument("--offset-deg", type=float, default=5.0)
    parser.add_argument("--distance-m", type=float, default=10.0, help="sim mode: drive at least this far (m)")
    parser.add_argument(
        "--tum-dir", type=Path, default=None, help="sim mode: keep the drive's TUM trajectories (evo's ATE / RPE) here"
    )


def _yaw_err_deg(T_true: F64, T_est: F64, world_up_z: bool) -> float:
    if world_up_z:
        # camera optical axis heading in the world xy plane
        a = T_true[:3, 2]
        b = T_est[:3, 2]
        return abs(math.degrees(math.atan2(a[0] * b[1] - a[1] * b[0], a[0] * b[0] + a[1] * b[1])))
    return math.degrees(pose_delta(T_true, T_est)[1])


def summarize(errs_m: list[float], yaw_deg: list[float]) -> dict[str, float]:
    e = np.asarray(errs_m)
    y = np.asarray(yaw_deg)
    return {
        "rms_m": float(np.sqrt(np.mean(e**2))) if e.size else float("nan"),
        "final_m": float(e[-1]) if e.size else float("nan"),
        "max_m": float(e.max()) if e.size else float("nan"),
        "rms_yaw_deg": float(np.sqrt(np.mean(y**2))) if y.size else float("nan"),
    }


def perturb(T: F64, rng: np.random.Generator, offset_m: float, offset_deg: float) -> F64:
    d = rng.normal(size=3)
    d *= offset_m / np.linalg.norm(d)
    a = rng.normal(size=3)
    a *= math.radians(offset_deg) / np.linalg.norm(a)
    R, _ = cv2.Rodrigues(a)
    out: F64 = T @ make_T(np.asarray(R, np.float64), d)
    return out


def eval_tum(path: str, seed: int, voxel_m: float, offset_m: float, offset_deg: float) -> dict[str, Any]:
    src = TumFolder(path)
    if not src.has_groundtruth:
        raise SystemExit(f"{path}: the sequence has no groundtruth.txt")
    frames = [src.frame(i) for i in range(len(src))]
    intr = frames[0].intrinsics
    rng = np.random.default_rng(seed)
    reloc = Relocalizer()
    per: list[dict[str, Any]] = []
    raw_e, raw_y, cor_e, cor_y = [], [], [], []
    for i, q in enumerate(frames):
        assert q.T_world_camera_truth is not None
        m = PointMap(voxel_m=voxel_m)
        for j, f in enumerate(frames):
            if j != i and f.T_world_camera_truth is not None:
                m.integrate(f.rgb, f.depth_m, intr, f.T_world_camera_truth)
        T_true = q.T_world_camera_truth
        T_claim = perturb(T_true, rng, offset_m, offset_deg)
        t0 = time.perf_counter()

        def render_fn(T: F64, m: PointMap = m) -> View:
            return render(m, T, intr)

        r = reloc.relocalize(render_fn, q.rgb, intr, T_claim, q.depth_m)
        ms = (time.perf_counter() - t0) * 1e3
        e_raw, a_raw = pose_delta(T_true, T_claim)
        e_cor, a_cor = pose_delta(T_true, r.T_world_camera)
        raw_e.append(e_raw)
        raw_y.append(math.degrees(a_raw))
        cor_e.append(e_cor)
        cor_y.append(math.degrees(a_cor))
        per.append(
            {
                "frame": i,
                "stamp_s": q.stamp_s,
                "accepted": r.accepted,
                "reason": r.reason,
                "inliers": r.inliers,
                "matches": r.matches,
                "rms_px": r.rms_px,
                "raw_m": e_raw,
                "raw_deg": math.degrees(a_raw),
                "corrected_m": e_cor,
                "corrected_deg": math.degrees(a_cor),
                "ms": ms,
                "map_points": len(m),
            }
        )
    return {
        "mode": "tum",
        "sequence": path,
        "seed": seed,
        "offset_m": offset_m,
        "offset_deg": offset_deg,
        "note": "rms_yaw_deg is the full rotation error (the dataset's world is not z-up)",
        "raw": summarize(raw_e, raw_y),
        "corrected": summarize(cor_e, cor_y),
        "accepted": int(sum(p["accepted"] for p in per)),
        "queries": len(per),
        "per_query": per,
    }


def eval_sim(seed: int, voxel_m: float, distance_m: float, tum_dir: Path | None = None) -> dict[str, Any]:
    from resight_evals import rover_drive as sim_drive

    return sim_drive.run(seed=seed, voxel_m=voxel_m, distance_m=distance_m, tum_dir=tum_dir)


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s")
    if args.sequence:
        out = eval_tum(args.sequence, args.seed, args.voxel_m, args.offset_m, args.offset_deg)
    else:
        out = eval_sim(args.seed, args.voxel_m, args.distance_m, args.tum_dir)
    if args.json:
        sys.stdout.write(json.dumps(out) + "\n")  # the one JSON object on stdout
    else:
        for k in ("raw", "corrected"):
            sys.stdout.write(f"{k}: {json.dumps(out[k])}\n")
    return 0
