"""The Open3D side of ``resight bench render``: one comparison per process, so a hang cannot stall the bench.

``python -m resight_evals.bench_render_open3d METHOD DIR`` reads the inputs ``bench_render`` wrote into
``DIR`` (``inputs.npz``: the noisy keyframes and their poses, the surfel centres and colours, the
held-out poses, the camera) and writes ``DIR/METHOD.npz`` (one depth image per held-out view, the
median ms per view, the method's own setup figures). Each finished view appends a line to
``DIR/METHOD.progress``, so a run that was stopped says how far it got.

Methods:

- ``open3d_raycast``: ``VoxelBlockGrid.ray_cast`` on a TSDF of the keyframes (active blocks only,
  ``range_map_down_factor`` 8). On some runs it never returns, repeating "Reallocating N fragments for
  EstimateRange ... Could not generate full range map" (Open3D issue 6821), which is why every
  method runs in its own process under a time limit;
- ``open3d_mesh_raycast``: ``RaycastingScene`` on the mesh extracted from that TSDF (colour by
  barycentric interpolation of the vertex colours; the extraction time is reported separately);
- ``open3d_project``: ``PointCloud.project_to_rgbd_image`` of the surfel centres (1-px points).
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from resight.geometry import inv_T

log = logging.getLogger(__name__)

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

METHODS = ("open3d_raycast", "open3d_mesh_raycast", "open3d_project")
DEPTH_MAX_M = 6.0  # keyframe depth used for fusion (as resight's map)


def _tensor(a: npt.NDArray[Any]) -> Any:
    """An Open3D tensor of an array (float64 stays float64: intrinsics and poses)."""
    import open3d.core as o3c

    return o3c.Tensor(np.ascontiguousarray(a))  # type: ignore[call-overload]


def timed(fn: Callable[[], Any], repeats: int) -> tuple[Any, float]:
    """(last result, median ms of ``repeats`` calls) after one warm-up call (first-call costs are not
    per-view costs)."""
    fn()
    ts = []
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append((time.perf_counter() - t0) * 1e3)
    return out, float(np.median(ts))


def _tsdf(inp: dict[str, Any], K: Any) -> tuple[Any, float]:
    """The keyframes fused into a TSDF ``VoxelBlockGrid``; (grid, ms per keyframe)."""
    import open3d as o3d
    import open3d.core as o3c

    vbg = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight", "color"),
        attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
        attr_channels=((1), (1), (3)),  # type: ignore[arg-type]
        voxel_size=float(inp["tsdf_voxel_m"]),
        block_resolution=8,
        block_count=60000,
        device=o3c.Device("CPU:0"),
    )
    t0 = time.perf_counter()
    for rgb, depth, T in zip(inp["kf_rgb"], inp["kf_depth"], inp["kf_poses"], strict=True):
        dimg = o3d.t.geometry.Image(_tensor(np.rint(depth * 1000).astype(np.uint16)))
        cimg = o3d.t.geometry.Image(_tensor(np.ascontiguousarray(rgb, dtype=np.uint8)))
        ext = _tensor(inv_T(T))
        coords = vbg.compute_unique_block_coordinates(dimg, K, ext, 1000.0, DEPTH_MAX_M)
        vbg.integrate(coords, dimg, cimg, K, K, ext, 1000.0, DEPTH_MAX_M)
    return vbg, 1e3 * (time.perf_counter() - t0) / len(inp["kf_poses"])


def _views(method: str, inp: dict[str, Any], progress: Path) -> tuple[list[F32], list[float], dict[str, float]]:
    """Depth of every held-out view by ``method``, the ms per view, and the method's setup figures."""
    import open3d as o3d

    cam = inp["intrinsics"]
    W, H = int(cam[0]), int(cam[1])
    K = _tensor(np.array([[cam[2], 0.0, cam[4]], [0.0, cam[3], cam[5]], [0.0, 0.0, 1.0]]))
    repeats = int(inp["repeats"])
    setup: dict[str, float] = {}
    render: Callable[[F64], F32]
    if method == "open3d_project":
        pcd = o3d.t.geometry.PointCloud(_tensor(inp["points"]))
        pcd.point.colors = _tensor(inp["colors"].astype(np.float32) / 255.0)

        def render(T: F64) -> F32:
            rgbd = pcd.project_to_rgbd_image(W, H, K, _tensor(inv_T(T)), depth_scale=1.0, depth_max=10.0)
            return np.asarray(rgbd.depth.as_tensor().numpy()[..., 0], np.float32)

    else:
        vbg, setup["tsdf_ms_per_keyframe"] = _tsdf(inp, K)
        active = vbg.hashmap().key_tensor()
        setup["tsdf_blocks"] = int(active.shape[0])
        if method == "open3d_raycast":

            def render(T: F64) -> F32:
                r = vbg.ray_cast(
                    block_coords=active,
                    intrinsic=K,
                    extrinsic=_tensor(inv_T(T)),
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

        elif method == "open3d_mesh_raycast":
            t0 = time.perf_counter()
            mesh = vbg.extract_triangle_mesh()
            setup["mesh_extract_s"] = time.perf_counter() - t0
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.t.geometry.TriangleMesh(mesh.vertex.positions, mesh.triangle.indices))
            vcol = mesh.vertex.colors.numpy()
            tris = mesh.triangle.indices.numpy()
            setup["mesh_triangles"] = int(tris.shape[0])

            def render(T: F64) -> F32:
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
                    vcol[tri[..., 0]] * w0[..., None]
                    + vcol[tri[..., 1]] * uv[..., 0:1]
                    + vcol[tri[..., 2]] * uv[..., 1:2]
                )
                col[~ok] = 0.0
                return np.where(ok, z, 0.0).astype(np.float32)

        else:
            raise ValueError(f"unknown method {method!r} (choose from {', '.join(METHODS)})")
    depths, times = [], []
    for k, T in enumerate(inp["views"]):

        def one(T: F64 = T) -> F32:
            return render(T)

        d, ms = timed(one, repeats)
        depths.append(d)
        times.append(ms)
        with progress.open("a") as f:
            f.write(f"view {k + 1} {ms:.1f} ms\n")
    return depths, times, setup


def main(argv: list[str]) -> int:
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s")
    if len(argv) != 2 or argv[0] not in METHODS:
        log.error("usage: python -m resight_evals.bench_render_open3d {%s} DIR", ",".join(METHODS))
        return 2
    method, work = argv[0], Path(argv[1])
    with np.load(work / "inputs.npz") as z:
        inp = {k: z[k] for k in z.files}
    log.info("%s: %d views", method, len(inp["views"]))
    depths, times, setup = _views(method, inp, work / f"{method}.progress")
    tmp = work / f"{method}.tmp.npz"
    arrays: dict[str, npt.NDArray[Any]] = {k: np.array(v) for k, v in setup.items()}
    np.savez(tmp, depths=np.array(depths), times_ms=np.array(times), **arrays)  # type: ignore[arg-type]
    tmp.rename(work / f"{method}.npz")  # whole or absent
    return 0


def camera_row(intr: Any) -> F64:
    """The intrinsics as the row ``inputs.npz`` stores: width, height, fx, fy, cx, cy."""
    return np.array([intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy], np.float64)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
