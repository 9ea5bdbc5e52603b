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
