"""Renderer and map messages ↔ arrays (no bus here; :mod:`resight.render.client` does the I/O)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from resight.geometry import T_to_pose, check_intrinsics, image_array, image_msg, pose_to_T
from resight.render.core import ALL, View
from resight.render.pointmap import PointMap, _check_pose
from resight.v1 import common_pb2, map_pb2, render_pb2

F64 = npt.NDArray[np.float64]


def render_request(
    poses: Sequence[F64] | npt.NDArray[np.float64],
    intr: common_pb2.CameraIntrinsics,
    *,
    want: frozenset[str] | set[str] = ALL,
    max_depth_m: float = 0.0,
) -> render_pb2.RenderRequest:
    return render_pb2.RenderRequest(
        T_world_camera=[T_to_pose(np.asarray(T, np.float64)) for T in poses],
        intrinsics=intr,
        want_color="color" in want,
        want_depth="depth" in want,
        want_point_ids="ids" in want,
        max_depth_m=max_depth_m,
    )


def parse_request(req: render_pb2.RenderRequest, max_views: int = 256) -> tuple[list[F64], set[str]]:
    """(poses, wanted outputs) of a request; ValueError naming the bad pose or intrinsics."""
    if not req.HasField("intrinsics"):
        raise ValueError("render request without intrinsics")
    try:
        check_intrinsics(req.intrinsics)
    except ValueError as exc:
        raise ValueError(f"intrinsics: {exc}") from None
    if not req.T_world_camera:
        raise ValueError("render request without poses")
    if len(req.T_world_camera) > max_views:
        raise ValueError(f"{len(req.T_world_camera)} poses in one request (at most {max_views})")
    poses = []
    for i, p in enumerate(req.T_world_camera):
        try:
            T = pose_to_T(p)
            _check_pose(T)
        except ValueError as exc:
            raise ValueError(f"pose {i}: {exc}") from None
        poses.append(T)
    want = {k for k, on in (("color", req.want_color), ("depth", req.want_depth), ("ids", req.want_point_ids)) if on}
    return poses, (want or set(ALL))


def view_msg(v: View, want: set[str] | frozenset[str] = ALL) -> render_pb2.RenderView:
    out = render_pb2.RenderView(T_world_camera=T_to_pose(v.T_world_camera), valid_ratio=v.valid_ratio)
    if "color" in want:
        out.color.CopyFrom(image_msg(v.color, "rgb8"))
    if "depth" in want:
        out.depth.CopyFrom(image_msg(v.depth_m, "32FC1"))
    if "ids" in want:
        out.point_ids.CopyFrom(image_msg(v.point_ids, "32SC1"))
    return out


def view_from_msg(m: render_pb2.RenderView, intr: common_pb2.CameraIntrinsics, map_version: int) -> View:
    h, w = int(intr.height), int(intr.width)
    color = np.array(image_array(m.color), np.uint8) if m.color.data else np.zeros((h, w, 3), np.uint8)
    depth = np.array(image_array(m.depth), np.float32) if m.depth.data else np.zeros((h, w), np.float32)
    ids = np.array(image_array(m.point_ids), np.int32) if m.point_ids.data else np.full((h, w), -1, np.int32)
    return View(
        color=color,
        depth_m=depth,
        point_ids=ids,
        valid_ratio=m.valid_ratio,
        T_world_camera=pose_to_T(m.T_world_camera),
        map_version=map_version,
        source="remote",
    )


def map_answer(pmap: PointMap, idx: npt.NDArray[np.int64], stats: map_pb2.MapStats, surfels: bool) -> map_pb2.MapAnswer:
    ans = map_pb2.MapAnswer(
        points_xyz_f32=pmap.points[idx].astype("<f4").tobytes(),
        colors_rgb8=pmap.colors[idx].tobytes(),
        point_ids_i64=pmap.ids[idx].astype("<i8").tobytes(),
        count=int(idx.size),
        stats=stats,
    )
    if surfels:
        ans.normals_f32 = pmap.normals[idx].astype("<f4").tobytes()
        ans.radii_f32 = pmap.radii[idx].astype("<f4").tobytes()
    return ans


def map_from_answer(ans: map_pb2.MapAnswer) -> PointMap:
    """The PointMap carried by a MapAnswer asked ``want_surfels``; ValueError if incomplete."""
    n = ans.count
    sizes = (len(ans.points_xyz_f32), len(ans.normals_f32), len(ans.radii_f32), len(ans.colors_rgb8))
    if sizes != (12 * n, 12 * n, 4 * n, 3 * n):
        raise ValueError(f"map answer with {n} points has inconsistent arrays {sizes} (ask with want_surfels)")
    ids = np.frombuffer(ans.point_ids_i64, "<i8") if len(ans.point_ids_i64) == 8 * n else None
    return PointMap.from_arrays(
        np.frombuffer(ans.points_xyz_f32, "<f4").reshape(-1, 3),
        np.frombuffer(ans.colors_rgb8, np.uint8).reshape(-1, 3),
        np.frombuffer(ans.normals_f32, "<f4").reshape(-1, 3),
        np.frombuffer(ans.radii_f32, "<f4"),
        ids,
        voxel_m=ans.stats.voxel_m or 0.01,
        version=int(ans.stats.map_version),
    )


def whole_map_query() -> map_pb2.MapQuery:
    """A region query covering any map (the renderer's sync), with surfels."""
    q = map_pb2.MapQuery(kind=map_pb2.MapQuery.KIND_REGION, want_surfels=True)
    big = 1.0e4
    q.min_corner_m.x = q.min_corner_m.y = q.min_corner_m.z = -big
    q.max_corner_m.x = q.max_corner_m.y = q.max_corner_m.z = big
    return q
