"""resight's renderer against Open3D's renderers on the same map and the same held-out views.

The simulator's world (``resight_sim.world.World``) is rendered from 56 keyframe poses around the
room; the noisy RGB-D frames (the rover camera's depth noise and holes) are fused both into
resight's surfel map (1.5 cm voxel: about 1.16 M surfels; ``--voxel-m`` smaller grows it, and a map
under ``--min-surfels`` is flagged) and, in a child process, into an Open3D TSDF
``VoxelBlockGrid``. Then, for 12 held-out views:

- ``resight``: ``resight.render.render`` at 640 x 480 (colour, depth and ids) on numba's threads;
  ``resight_1thread`` the same on one thread;
- ``resight_480x360`` / ``resight_480x360_1thread``: the tracker's anchor renders (the drone camera at
  the VO's working resolution, colour and depth);
- ``open3d_raycast``, ``open3d_mesh_raycast``, ``open3d_project``: see
  :mod:`resight_evals.bench_render_open3d`. Each runs in its own process under
  ``--open3d-timeout-s`` (``VoxelBlockGrid.ray_cast`` sometimes never returns, Open3D issue 6821): a
  hang is reported as ``{"status": "timeout", "limit_s": ..., "views_done": ...}``, a crash as
  ``{"status": "crashed", "returncode": ...}``, with the last lines of its log, and the bench goes on.

Each: median wall ms per view (``ms``) and process CPU ms (``cpu_ms``: what the render costs the
machine, other threads included), median |depth − truth| over pixels both have, its 90th
percentile, valid_ratio (pixels with depth / all pixels); resight's also the work of a view
(``View.stats``: blocks and surfels culled, surfels drawn, pixels tested). Truth is the simulator's noise-free
``World.render``. Timings on a shared machine are noisy: ``setup.load_avg`` has the 1-minute load
average before and after, and ratios within one run compare better than runs.

Run: ``resight bench render --json`` (one JSON object on stdout; logs on stderr; about a minute on
an idle 2-core machine, a few under load). ``--open3d ''`` skips the Open3D comparisons.

Measured 2026-12-15 on this 2-core machine (load average 1.9 -> 1.7, 1.16 M surfels, median ms per
view): resight 9.2 ms at 640 x 480 on 2 threads (15.0 ms CPU), 14.2 ms on one; 6.9 / 10.5 ms at the
tracker's 480 x 360; median depth error 1.41 mm (p90 2.9 cm), valid ratio 0.976. Open3D: ray_cast
189 ms, 8.68 mm, 0.973; mesh ray cast 77 ms, 3.86 mm, 0.778; point projection 14 ms, 4.30 mm,
0.415. The renderer before its culling and single-key rewrite, same bench at load 6.1 -> 4.5: 76 ms
on 2 threads, 59 ms on one, 86 / 49 ms at 480 x 360, the same depth error and valid ratio.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from resight.geometry import body_pose, camera_from_body, scaled_intrinsics
from resight.render import ALL, PointMap, View, render, warmup
from resight.v1 import common_pb2

from resight_evals.bench_render_open3d import METHODS as OPEN3D_METHODS
from resight_evals.bench_render_open3d import camera_row, timed

log = logging.getLogger(__name__)

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

TRACKER_WANT = frozenset({"color", "depth"})  # what the tracker's anchors read (resight_tracker.service.WANT)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--voxel-m", type=float, default=0.015, help="surfel map voxel (1.5 cm: ~1.16 M surfels)")
    parser.add_argument("--min-surfels", type=int, default=1_000_000, help="flag a smaller map (grow: --voxel-m)")
    parser.add_argument("--tsdf-voxel-m", type=float, default=0.01, help="Open3D TSDF voxel")
    parser.add_argument("--views", type=int, default=12, help="held-out views to render")
    parser.add_argument("--repeats", type=int, default=3, help="timed renders per view and method")
    parser.add_argument(
        "--open3d", default=",".join(OPEN3D_METHODS), help="Open3D comparisons to run, comma-separated ('' = none)"
    )
    parser.add_argument(
        "--open3d-timeout-s", type=float, default=300.0, help="wall-clock limit of each Open3D comparison's process"
    )


def keyframe_poses() -> list[F64]:
    """Camera poses covering the default room: a grid of stations, 8 headings, two heights."""
    out = []
    for x, y in ((0.0, 0.0), (2.2, 0.0), (4.6, 0.0), (1.0, -1.6), (1.0, 1.6), (4.2, -1.4), (4.2, 1.5)):
        for k in range(8):
            yaw = k * math.pi / 4 + 0.2 * (x - y)
            for z, pitch in ((1.1, 0.25), (0.35, -0.05)):
                if (k + int(z * 10)) % 2:  # alternate heights per heading: 8 views per station
                    out.append(camera_from_body(body_pose(x, y, z, yaw, pitch)))
    return out


def held_out_poses(n: int, rng: np.random.Generator) -> list[F64]:
    out = []
    for _ in range(n):
        x, y = rng.uniform(0.0, 4.5), rng.uniform(-1.5, 1.5)
        out.append(
            camera_from_body(
                body_pose(x, y, rng.uniform(0.3, 1.3), rng.uniform(-math.pi, math.pi), rng.uniform(-0.1, 0.3))
            )
        )
    return out


def _metrics(depths: list[F32], truths: list[F32], times_ms: list[float]) -> dict[str, Any]:
    errs, valid = [], []
    for d, t in zip(depths, truths, strict=True):
        both = (d > 0) & (t > 0) & np.isfinite(d)
        errs.append(np.abs(d[both] - t[both]))
        valid.append(float(np.mean((d > 0) & np.isfinite(d))))
    e = np.concatenate(errs) if errs else np.zeros(0)
    return {
        "status": "ok",
        "ms": float(np.median(times_ms)),
        "depth_err_m": float(np.median(e)) if e.size else float("nan"),
        "depth_err_p90_m": float(np.percentile(e, 90)) if e.size else float("nan"),
        "valid_ratio": float(np.mean(valid)),
    }


def run_isolated(cmd: list[str], limit_s: float, log_file: Path) -> dict[str, Any]:
    """Run ``cmd`` (its stdout and stderr into ``log_file``) for at most ``limit_s`` seconds.

    ``{"status": "ok", "wall_s"}``; a process still running at the limit is killed and reported as
    ``{"status": "timeout", "limit_s", "log_tail"}``, one that failed as ``{"status": "crashed",
    "returncode", "log_tail"}`` (a negative return code is the signal that ended it).
    """
    t0 = time.perf_counter()
    with log_file.open("wb") as f:
        p = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=f, stderr=subprocess.STDOUT)
        try:
            rc = p.wait(timeout=limit_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
            return {"status": "timeout", "limit_s": limit_s, "log_tail": _tail(log_file)}
    if rc != 0:
        return {"status": "crashed", "returncode": rc, "log_tail": _tail(log_file)}
    return {"status": "ok", "wall_s": time.perf_counter() - t0}


def _tail(path: Path, lines: int = 6, max_bytes: int = 65536) -> list[str]:
    """The last distinct lines of a log (a hang repeats one message thousands of times)."""
    with path.open("rb") as f:
        f.seek(max(0, path.stat().st_size - max_bytes))
        text = f.read().decode("utf-8", "replace")
    out: list[str] = []
    for line in reversed(text.splitlines()):
        s = line.strip()[:300]
        if s and s not in out:
            out.append(s)
        if len(out) == lines:
            break
    return out[::-1]


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s")
    methods = [m for m in args.open3d.split(",") if m]
    unknown = set(methods) - set(OPEN3D_METHODS)
    if unknown:
        raise SystemExit(f"--open3d: unknown {sorted(unknown)} (choose from {', '.join(OPEN3D_METHODS)})")
    # Open3D's C++ logger (the simulator's truth renderer) writes to stdout: point fd 1 at stderr
    # while it runs, so stdout carries exactly one JSON object
    sys.stdout.flush()
    out_fd = os.dup(1)
    os.dup2(2, 1)
    try:
        out = _run(args, methods)
    finally:
        sys.stdout.flush()
        os.dup2(out_fd, 1)
        os.close(out_fd)
    if args.json:
        sys.stdout.write(json.dumps(out) + "\n")  # the one JSON object on stdout
    else:
        for k, v in out.items():
            if k != "setup":
                sys.stdout.write(f"{k:26s} {json.dumps(v)}\n")
    return 0


def _resight(
    pmap: PointMap,
    views: list[F64],
    truths: list[F32],
    intr: common_pb2.CameraIntrinsics,
    want: frozenset[str],
    threads: int | None,
    repeats: int,
) -> dict[str, Any]:
    depths, times, cpu = [], [], []
    stats: dict[str, list[int]] = {}
    for T in views:

        def one(T: F64 = T) -> View:
            return render(pmap, T, intr, want=want, threads=threads)

        c0 = time.process_time()
        v, ms = timed(one, repeats)
        cpu.append((time.process_time() - c0) * 1e3 / (repeats + 1))
        depths.append(v.depth_m)
        times.append(ms)
        for k, n in v.stats.items():
            stats.setdefault(k, []).append(n)
    # what a view costs in work (median per view): surfels culled and drawn, pixels tested
    work = {k: int(np.median(n)) for k, n in stats.items()}
    return {**_metrics(depths, truths, times), "cpu_ms": float(np.median(cpu)), **work}


def _run(args: argparse.Namespace, methods: list[str]) -> dict[str, Any]:
    from resight_sim.lockstep import drone_intrinsics, rover_intrinsics
    from resight_sim.rover import DepthParams, rgbd_noise
    from resight_sim.world import World

    load0 = os.getloadavg()[0]
    rng = np.random.default_rng(args.seed)
    world = World.load(seed=args.seed)
    intr: common_pb2.CameraIntrinsics = rover_intrinsics()
    warmup()

    # --- the keyframes into the surfel map (and, saved, into the Open3D processes' TSDF) --------
    pmap = PointMap(voxel_m=args.voxel_m)
    kf_poses = keyframe_poses()
    kf_rgb, kf_depth = [], []
    t_fuse = 0.0
    noise_rng = np.random.default_rng([args.seed, 7])
    for i, T in enumerate(kf_poses):
        rgb, depth = world.render(T, intr)
        rgb, depth = rgbd_noise(rgb, depth, noise_rng, DepthParams())
        kf_rgb.append(rgb)
        kf_depth.append(depth)
        t0 = time.perf_counter()
        pmap.integrate(rgb, depth, intr, T, max_depth_m=6.0)
        t_fuse += time.perf_counter() - t0
        log.info("keyframe %d/%d: %d surfels", i + 1, len(kf_poses), len(pmap))
    if len(pmap) < args.min_surfels:
        log.warning(
            "the map has %d surfels, fewer than --min-surfels %d (a smaller --voxel-m grows it)",
            len(pmap),
            args.min_surfels,
        )

    views = held_out_poses(args.views, rng)
    truths = [world.render(T, intr)[1] for T in views]
    # the tracker's anchors: the drone camera at the VO's working resolution (half of 960 x 720)
    intr_vo = scaled_intrinsics(drone_intrinsics(), 0.5)
    truths_vo = [world.render(T, intr_vo)[1] for T in views]

    out: dict[str, Any] = {}
    for name, cam, tr, want, threads in (
        ("resight", intr, truths, ALL, None),
        ("resight_1thread", intr, truths, ALL, 1),
        (f"resight_{intr_vo.width}x{intr_vo.height}", intr_vo, truths_vo, TRACKER_WANT, None),
        (f"resight_{intr_vo.width}x{intr_vo.height}_1thread", intr_vo, truths_vo, TRACKER_WANT, 1),
    ):
        out[name] = _resight(pmap, views, tr, cam, want, threads, args.repeats)
        log.info("%s: %.1f ms per view", name, out[name]["ms"])

    # --- Open3D, each comparison in its own process under a time limit --------------------------
    setup: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="resight-bench-render-") as tmp:
        work = Path(tmp)
        if methods:
            np.savez(
                work / "inputs.npz",
                kf_rgb=np.array(kf_rgb),
                kf_depth=np.array(kf_depth),
                kf_poses=np.array(kf_poses),
                points=pmap.points,
                colors=pmap.colors,
                views=np.array(views),
                intrinsics=camera_row(intr),
                tsdf_voxel_m=args.tsdf_voxel_m,
                repeats=args.repeats,
            )
        for m in methods:
            log.info("%s: in its own process (limit %.0f s)", m, args.open3d_timeout_s)
            cmd = [sys.executable, "-m", "resight_evals.bench_render_open3d", m, str(work)]
            status = run_isolated(cmd, args.open3d_timeout_s, work / f"{m}.log")
            progress = work / f"{m}.progress"
            done = len(progress.read_text().splitlines()) if progress.exists() else 0
            if status["status"] != "ok":
                out[m] = {**status, "views_done": done}
                log.error("%s: %s after %d of %d views", m, status["status"], done, len(views))
                continue
            with np.load(work / f"{m}.npz") as z:
                out[m] = _metrics(list(z["depths"]), truths, list(z["times_ms"]))
                setup.update({k: z[k].item() for k in z.files if k not in ("depths", "times_ms")})
            out[m]["wall_s"] = status["wall_s"]
    raycast = out.get("open3d_raycast", {})
    out["speedup_vs_raycast"] = raycast["ms"] / out["resight"]["ms"] if raycast.get("status") == "ok" else None
    out["setup"] = {
        "width": int(intr.width),
        "height": int(intr.height),
        "tracker_width": int(intr_vo.width),
        "tracker_height": int(intr_vo.height),
        "keyframes": len(kf_poses),
        "views": len(views),
        "repeats": args.repeats,
        "surfels": len(pmap),
        "min_surfels": args.min_surfels,
        "surfels_ok": len(pmap) >= args.min_surfels,
        "voxel_m": args.voxel_m,
        "tsdf_voxel_m": args.tsdf_voxel_m,
        "open3d_timeout_s": args.open3d_timeout_s,
        **setup,
        "fuse_ms_per_keyframe": 1e3 * t_fuse / len(kf_poses),
        "cpus": os.cpu_count(),
        "load_avg": [load0, os.getloadavg()[0]],
        "truth": "resight_sim World.render (noise-free)",
        "keyframe_depth": "resight_sim rgbd_noise (noise, holes)",
    }
    return out
