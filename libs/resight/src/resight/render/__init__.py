"""resight's embedded renderer: a coloured surfel map drawn by a numba z-buffer splat.

Stable API (used in-process by the tracker, the mission and the renderer service)::

    from resight.render import PointMap, View, render, render_batch
    from resight.render import predict            # predictive scene generation, feature tracks

    m = PointMap(voxel_m=0.01)                    # or PointMap.from_rgbd(rgb, depth_m, intr, T)
    m.integrate(rgb_u8, depth_m_f32, intr, T_world_camera)   # fuse an RGB-D frame (m.version += 1)
    v = render(m, T_world_camera, intr)           # View: .color (H,W,3 u8), .depth_m (H,W f32, 0 = none),
                                                  #       .point_ids (H,W i32 row into m.points, -1 = none),
                                                  #       .valid_ratio, .map_version
    xyz = m.points[v.point_ids[y, x]]             # the surfel behind a pixel
    xyz, ok = lift(v, intr, uv)                   # exact 3-D points behind sub-pixel features (N, 2)
    views = render_batch(m, [T1, T2, ...], intr)  # many candidate poses

``intr`` is a ``resight.v1.common_pb2.CameraIntrinsics`` (``resight.geometry.intrinsics(...)``);
poses are 4x4 float64 ``T_world_camera`` (OpenCV camera: x right, y down, z forward). Bad
intrinsics or a non-rigid pose raise ``ValueError`` naming the problem.

Over the bus: ``resight.render.client.render_remote_or_local(node, m, poses, intr)`` asks the
renderer service (``keys.RENDER_VIEW``) and falls back to this library when nobody answers.
The first call compiles the kernels (cached on disk by numba); call :func:`warmup` at start.

Cost (``resight bench render --json``: the simulator's room fused from 56 noisy keyframes into
1.16 M surfels, 12 held-out views, this 2-core machine at load ~1.8): a 640 x 480 view (colour,
depth, ids) 9.2 ms on numba's 2 threads, 14 ms on one (``render(..., threads=1)``); the tracker's
480 x 360 anchor view (colour, depth) 6.9 / 10.5 ms; 1.4 mm median depth error, valid ratio 0.976
(Open3D's TSDF ``ray_cast`` of the same keyframes: 189 ms, 8.7 mm, 0.973). Blocks of surfels outside
the view, and blocks and surfels behind what the nearer quarter of the blocks drew, are skipped
without changing a pixel (``render(..., cull=False)`` draws everything: the tests' reference).
Where the time goes: :mod:`resight.render._splat`. When the other core is busy with other work two
threads take about as long as one and more CPU (``threads=1`` or ``NUMBA_NUM_THREADS=1``).
"""

from __future__ import annotations

from resight.render.core import ALL, View, lift, render, render_batch, warmup
from resight.render.pointmap import PointMap, backproject, check_depth

__all__ = [
    "ALL",
    "PointMap",
    "View",
    "backproject",
    "check_depth",
    "lift",
    "render",
    "render_batch",
    "warmup",
]
