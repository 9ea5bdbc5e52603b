"""The renderer service gives the same images as the in-process library; bad requests → error replies."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from resight.bus import keys
from resight.bus.node import Node, RequestError
from resight.geometry import T_to_pose, body_pose, camera_from_body, image_msg, intrinsics
from resight.render import PointMap, render
from resight.render.client import RendererUnavailable, render_remote, render_remote_or_local
from resight.render.wire import render_request
from resight.v1 import common_pb2, map_pb2, render_pb2
from resight_map_store.service import MapStoreService
from resight_map_store.settings import MapStoreSettings
from resight_renderer.service import RendererService
from resight_renderer.settings import RendererSettings
from resight_sim.world import World

INTR = intrinsics(160, 120, 100.0, 100.0, 79.5, 59.5)


@pytest.fixture(scope="module")
def frames() -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    world = World.load(seed=0)
    out = []
    for i, yaw in enumerate(np.linspace(-1.2, 1.2, 4)):
        T = camera_from_body(body_pose(0.3 * i, 0.0, 0.25, float(yaw)))
        rgb, depth = world.render(T, INTR)
        out.append((rgb, depth, T))
    return out


def keyframe(i: int, rgb: np.ndarray, depth: np.ndarray, T: np.ndarray) -> map_pb2.MapKeyframe:
    return map_pb2.MapKeyframe(
        header=common_pb2.Header(stamp_ns=i),
        keyframe_id=f"kf{i}",
        vehicle_id="rover/0",
        source=map_pb2.MapKeyframe.SOURCE_ROVER,
        T_world_camera=T_to_pose(T),
        intrinsics=INTR,
        color=image_msg(rgb, "rgb8"),
        depth=image_msg(np.rint(depth * 1000).astype(np.uint16), "16UC1"),
        depth_scale=1000.0,
    )


@pytest.fixture
def stack(make_node: Callable[..., Node], tmp_path: Path) -> Iterator[tuple[MapStoreService, RendererService]]:
    store = MapStoreService(make_node(), MapStoreSettings(db=tmp_path / "m.sqlite", voxel_m=0.02, stats_period_s=0.1))
    renderer = RendererService(make_node(), RendererSettings(sync_min_period_s=0.0))
    store.start()
    renderer.start()
    yield store, renderer
    renderer.close()
    store.close()


def test_service_equals_library_and_follows_the_store(
    stack: tuple[MapStoreService, RendererService], make_node: Callable[..., Node], frames: list
) -> None:
    store, renderer = stack
    client = make_node()
    local = PointMap(voxel_m=0.02)
    for i, (rgb, depth, T) in enumerate(frames):
        assert client.request(keys.MAP_KEYFRAME, keyframe(i, rgb, depth, T), map_pb2.KeyframeAck).stored
        depth_mm = np.rint(depth * 1000).astype(np.uint16)
        local.integrate(rgb, depth_mm.astype(np.float32) / np.float32(1000.0), INTR, T, max_depth_m=6.0)
    t0 = time.monotonic()
    while renderer.map.version != store.builder.map.version or len(renderer.map) != len(local):
        assert time.monotonic() - t0 < 20, "the renderer never synced with the map store"
        time.sleep(0.05)
    poses = [camera_from_body(body_pose(0.5, 0.1, 0.3, a)) for a in (-0.5, 0.0, 0.6)]
    remote = render_remote_or_local(client, None, poses, INTR)
    assert [v.source for v in remote] == ["remote"] * 3
    for v, T in zip(remote, poses, strict=True):
        ref = render(local, T, INTR)
        assert ref.valid_ratio > 0.5
        np.testing.assert_array_equal(v.depth_m, ref.depth_m)
        np.testing.assert_array_equal(v.color, ref.color)
        np.testing.assert_array_equal(v.point_ids, ref.point_ids)
        np.testing.assert_allclose(v.T_world_camera, T, atol=1e-9)
        assert v.map_version == renderer.map.version


def test_fallback_to_local_when_no_renderer(make_node: Callable[..., Node], frames: list) -> None:
    rgb, depth, T = frames[1]
    m = PointMap.from_rgbd(rgb, depth, INTR, T, voxel_m=0.02)
    node = make_node()  # nobody renders on this test's key prefix
    views = render_remote_or_local(node, m, [T], INTR, timeout_s=0.3)
    assert views[0].source == "local"
    np.testing.assert_array_equal(views[0].depth_m, render(m, T, INTR).depth_m)
    with pytest.raises(RendererUnavailable):
        render_remote(node, [T], INTR, timeout_s=0.3)


def test_bad_requests_get_error_replies(make_node: Callable[..., Node]) -> None:
    svc = RendererService(make_node(), RendererSettings(), pmap=PointMap())
    svc.start()
    try:
        client = make_node()
        req = render_request([np.eye(4), np.eye(4)], INTR)
        req.T_world_camera[1].orientation.w = 0.0  # zero quaternion: a singular pose on the wire
        with pytest.raises(RequestError, match="pose 1: pose has a zero quaternion"):
            client.request(keys.RENDER_VIEW, req, render_pb2.RenderResponse)
        req.T_world_camera[1].orientation.w = 1.0
        req.T_world_camera[1].position_m.x = math.inf
        with pytest.raises(RequestError, match="pose 1: pose has a non-finite value"):
            client.request(keys.RENDER_VIEW, req, render_pb2.RenderResponse)
        with pytest.raises(ValueError, match="focal length"):
            render_remote(client, [np.eye(4)], intrinsics(160, 120, -5.0, 100.0, 80, 60))
        with pytest.raises(ValueError, match="image size"):
            render_remote(client, [np.eye(4)], intrinsics(100000, 120, 100.0, 100.0, 80, 60))
        ok = render_remote(client, [np.eye(4)], INTR)  # and it still answers
        assert ok[0].valid_ratio == 0.0 and ok[0].depth_m.shape == (120, 160)
        assert math.isfinite(ok[0].valid_ratio)
    finally:
        svc.close()
