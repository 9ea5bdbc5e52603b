"""resight's renderer against Open3D's renderers on the same map and the same 640 x 480 views.

The simulator's world (``resight_sim.world.World``) is rendered from keyframe poses around the
room; the noisy RGB-D frames (the rover camera's depth noise and holes) are fused both into
resight's surfel map and into an Open3D TSDF ``VoxelBlockGrid``. Then, for held-out views:

- ``resight``: ``resight.render.render`` on the surfel map;
- ``open3d_raycast``: ``VoxelBlockGrid.ray_cast`` (active blocks only, range_map_down_factor 8);
- ``open3d_mesh_raycast``: ``RaycastingScene`` on the mesh extracted from the TSDF (colour by
  barycentric interpolation of vertex colours; extraction time reported separately);
- ``open3d_project``: ``PointCloud.project_to_rgbd_image`` of the surfel centres (1-px points).

Each: median ms per view, median |depth − truth| over pixels both have, valid_ratio (pixels with
depth / all pixels). Truth is the simulator's noise-free ``World.render``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import time
from typing import Any

import numpy as np
import numpy.typing as npt
from resight.geometry import K_of, body_pose, camera_from_body, inv_T
from resight.render import PointMap, render, warmup
from resight.v1 import common_pb2

log = logging.getLogger(__name__)

F64 = npt.NDArray[np.float64]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--voxel-m", type=float, default=0.015, help="surfel map voxel (1.5 cm: ~1.2 M surfels)")
    parser.add_argument("--tsdf-voxel-m", type=float, default=0.01, help="Open3D TSDF voxel")
    parser.add_argument("--views", type=int, default=12, help="held-out views to render")
    parser.add_argument("--repeats", type=int, default=3, help="timed renders per view and method")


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


def _metrics(
    depths: list[npt.NDArray[np.float32]], truths: list[npt.NDArray[np.float32]], times_ms: list[float]
) -> dict[str, float]:
    errs, valid = [], []
    for d, t in zip(depths, truths, strict=True):
        both = (d > 0) & (t > 0) & np.isfinite(d)
        errs.append(np.abs(d[both] - t[both]))
        valid.append(float(np.mean((d > 0) & np.isfinite(d))))
    e = np.concatenate(errs) if errs else np.zeros(0)
    return {
        "ms": float(np.median(times_ms)),
        "depth_err_m": float(np.median(e)) if e.size else float("nan"),
        "depth_err_p90_m": float(np.percentile(e, 90)) if e.size else float("nan"),
        "valid_ratio": float(np.mean(valid)),
    }


def _tensor(a: npt.NDArray[Any]) -> Any:
    """An Open3D tensor of an array (float64 stays float64: intrinsics and poses)."""
    import open3d.core as o3c

    return o3c.Tensor(np.ascontiguousarray(a))  # type: ignore[call-overload]


def _timed(fn: Any, repeats: int) -> tuple[Any, float]:
    fn()  # warm (first-call costs are not per-view costs)
    ts = []
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append((time.perf_counter() - t0) * 1e3)
    return out, float(np.median(ts))


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s")
    # Open3D's C++ logger writes warnings to stdout: point fd 1 at stderr while it runs, so stdout
    # carries exactly one JSON object
    sys.stdout.flush()
    out_fd = os.dup(1)
    os.dup2(2, 1)
    try:
        out = _run(args)
    finally:
        sys.stdout.flush()
        os.dup2(out_fd, 1)
        os.close(out_fd)
    if args.json:
        sys.stdout.write(json.dumps(out) + "\n")  # the one JSON object on stdout
    else:
        for k in ("resight", "open3d_raycast", "open3d_mesh_raycast", "open3d_project"):
            sys.stdout.write(f"{k:22s} {json.dumps(out[k])}\n")
        sys.stdout.write(f"speedup_vs_raycast {out['speedup_vs_raycast']:.1f}\n")
    return 0


def _run(args: argparse.Namespace) -> dict[str, Any]:
    import open3d as o3d
    import open3d.core as o3c
    from resight_sim.lockstep import rover_intrinsics
    from resight_sim.rover import DepthParams, rgbd_noise
    from resight_sim.world import World

    rng = np.random.default_rng(args.seed)
    world = World.load(seed=args.seed)
    intr: common_pb2.CameraIntrinsics = rover_intrinsics()
    W, H = int(intr.width), int(intr.height)
    K = _tensor(K_of(intr))
    warmup()

    # --- the same keyframes into both maps -------------------------------------------------------
    pmap = PointMap(voxel_m=args.voxel_m)
    vbg = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight", "color"),
        attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
        attr_channels=((1), (1), (3)),  # type: ignore[arg-type]
        voxel_size=args.tsdf_voxel_m,
        block_resolution=8,
        block_count=60000,
        device=o3c.Device("CPU:0"),
    )
    kf_poses = keyframe_poses()
    t_fuse = t_tsdf = 0.0
    noise_rng = np.random.default_rng([args.seed, 7])
    for i, T in enumerate(kf_poses):
        rgb, depth = world.render(T, intr)
        rgb, depth = rgbd_noise(rgb, depth, noise_rng, DepthParams())
        t0 = time.perf_counter()
        pmap.integrate(rgb, depth, intr, T, max_depth_m=6.0)
        t1 = time.perf_counter()
        dimg = o3d.t.geometry.Image(_tensor(np.rint(depth * 1000).astype(np.uint16)))
        cimg = o3d.t.geometry.Image(_tensor(np.ascontiguousarray(rgb, dtype=np.uint8)))
        ext = _tensor(inv_T(T))
        coords = vbg.compute_unique_block_coordinates(dimg, K, ext, 1000.0, 6.0)
        vbg.integrate(coords, dimg, cimg, K, K, ext, 1000.0, 6.0)
        t2 = time.perf_counter()
        t_fuse += t1 - t0
        t_tsdf += t2 - t1
        log.info("keyframe %d/%d: %d surfels", i + 1, len(kf_poses), len(pmap))
    t0 = time.perf_counter()
    mesh = vbg.extract_triangle_mesh()
    t_mesh = time.perf_counter() - t0
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh(mesh.vertex.positions, mesh.triangle.indices))
    vcol = mesh.vertex.colors.numpy()
    tris = mesh.triangle.indices.numpy()
    pcd = o3d.t.geometry.PointCloud(_tensor(pmap.points))
    pcd.point.colors = _tensor(pmap.colors.astype(np.float32) / 255.0)
    active = vbg.hashmap().key_tensor()

    views = held_out_poses(args.views, rng)
    truths = [world.render(T, intr)[1] for T in views]
    res: dict[str, tuple[list[npt.NDArray[np.float32]], list[float]]] = {
        k: ([], []) for k in ("resight", "open3d_raycast", "open3d_mesh_raycast", "open3d_project")
    }
    for T in views:
        ext = _tensor(inv_T(T))

        v, ms = _timed(lambda T=T: render(pmap, T, intr), args.repeats)
        res["resight"][0].append(v.depth_m)
        res["resight"][1].append(ms)

        def raycast(ext: Any = ext) -> npt.NDArray[np.float32]:
            r = vbg.ray_cast(
                block_coords=active,
                intrinsic=K,
                extrinsic=ext,
                width=W,
                height=H,
                render_attributes=["depth", "color"],
                depth_scale=1.0,
                depth_min=0.1,
                depth_max=10.0,
                weight_threshold=1.0,
                range_map_down_factor=8,
            )
            return np.asarray(r["depth"].numpy()[..., 0], np.float32)

        d, ms = _timed(raycast, args.repeats)
        res["open3d_raycast"][0].append(d)
        res["open3d_raycast"][1].append(ms)

        def mesh_cast(T: F64 = T) -> npt.NDArray[np.float32]:
            rays = scene.create_rays_pinhole(K, _tensor(inv_T(T)), W, H)
            hit = scene.cast_rays(rays)
            t_hit = hit["t_hit"].numpy()
            dirs = rays.numpy()[..., 3:]
            z = t_hit * (dirs @ inv_T(T)[:3, :3].T)[..., 2]
            prim = hit["primitive_ids"].numpy()
            uv = hit["primitive_uvs"].numpy()
            ok = np.isfinite(z)
            tri = tris[np.where(ok, prim, 0)]
            w0 = 1.0 - uv[..., 0] - uv[..., 1]
            col = (
                vcol[tri[..., 0]] * w0[..., None] + vcol[tri[..., 1]] * uv[..., 0:1] + vcol[tri[..., 2]] * uv[..., 1:2]
            )
            col[~ok] = 0.0
            return np.where(ok, z, 0.0).astype(np.float32)

        d, ms = _timed(mesh_cast, args.repeats)
        res["open3d_mesh_raycast"][0].append(d)
        res["open3d_mesh_raycast"][1].append(ms)

        def project(ext: Any = ext) -> npt.NDArray[np.float32]:
            rgbd = pcd.project_to_rgbd_image(W, H, K, ext, depth_scale=1.0, depth_max=10.0)
            return np.asarray(rgbd.depth.as_tensor().numpy()[..., 0], np.float32)

        d, ms = _timed(project, args.repeats)
        res["open3d_project"][0].append(d)
        res["open3d_project"][1].append(ms)

    out: dict[str, Any] = {k: _metrics(d, truths, t) for k, (d, t) in res.items()}
    out["speedup_vs_raycast"] = out["open3d_raycast"]["ms"] / out["resight"]["ms"]
    out["setup"] = {
        "width": W,
        "height": H,
        "keyframes": len(kf_poses),
        "views": len(views),
        "repeats": args.repeats,
        "surfels": len(pmap),
        "voxel_m": args.voxel_m,
        "tsdf_voxel_m": args.tsdf_voxel_m,
        "tsdf_blocks": int(active.shape[0]),
        "mesh_triangles": int(tris.shape[0]),
        "mesh_extract_s": t_mesh,
        "fuse_ms_per_keyframe": 1e3 * t_fuse / len(kf_poses),
        "tsdf_ms_per_keyframe": 1e3 * t_tsdf / len(kf_poses),
        "truth": "resight_sim World.render (noise-free)",
        "keyframe_depth": "resight_sim rgbd_noise (noise, holes)",
    }
    return out
