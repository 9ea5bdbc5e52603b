"""Garbage into the renderer (issue 16, item 6): render requests of the right type with arbitrary content
(hypothesis). A request is answered or refused with ``ValueError`` naming the problem (the queryable's
error reply); and a valid request after the garbage still renders the wall where it is."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from resight import geometry
from resight.bus.node import Node
from resight.render import PointMap
from resight.testing import garbage as g
from resight.v1 import render_pb2
from resight_renderer.service import RendererService
from resight_renderer.settings import RendererSettings

INTR = geometry.intrinsics(16, 12, 14.0, 14.0, 7.5, 5.5)


def wall_map(depth_m: float = 2.0) -> PointMap:
    """A textured wall ``depth_m`` in front of a camera at the origin looking along +z."""
    pm = PointMap(voxel_m=0.01)
    big = geometry.intrinsics(64, 48, 56.0, 56.0, 31.5, 23.5)
    rgb = np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    pm.integrate(rgb, np.full((48, 64), depth_m, np.float32), big, np.eye(4))
    return pm


requests = st.one_of(
    g.parsed(render_pb2.RenderRequest),
    st.builds(
        lambda intr, poses, d, c, i, far: render_pb2.RenderRequest(
            intrinsics=intr, T_world_camera=poses, want_depth=d, want_color=c, want_point_ids=i, max_depth_m=far
        ),
        g.intrinsics().filter(lambda i: i.width * i.height <= 64 * 64),  # huge accepted sizes: see the report
        st.lists(g.poses(), max_size=3),
        st.booleans(),
        st.booleans(),
        st.booleans(),
        g.weird_floats,
    ),
)


def test_any_render_request_is_answered_or_refused_by_name(make_node: Callable[..., Node]) -> None:
    svc = RendererService(make_node(), RendererSettings(), pmap=wall_map())

    @settings(
        max_examples=40, deadline=None, database=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
    )
    @given(requests)
    def run(req: render_pb2.RenderRequest) -> None:
        try:
            ans = svc._on_request(req, "k")
        except ValueError as exc:
            assert str(exc)
        else:
            assert len(ans.views) == len(req.T_world_camera) and math.isfinite(ans.render_ms)

    run()
    # huge but valid intrinsics: refused by the pixel budget, nothing rendered
    huge = geometry.intrinsics(8192, 8192, 5000.0, 5000.0, 4095.5, 4095.5)
    with pytest.raises(ValueError, match="67108864 pixels"):
        svc._on_request(render_pb2.RenderRequest(intrinsics=huge, T_world_camera=[geometry.T_to_pose(np.eye(4))]), "k")
    req = render_pb2.RenderRequest(intrinsics=INTR, T_world_camera=[geometry.T_to_pose(np.eye(4))], want_depth=True)
    (view,) = svc._on_request(req, "k").views
    depth = np.frombuffer(view.depth.data, np.float32 if view.depth.encoding == "32FC1" else np.uint16)
    centre = depth.reshape(12, 16)[6, 8] / (1.0 if view.depth.encoding == "32FC1" else view.depth_scale)
    assert centre == pytest.approx(2.0, abs=0.02)


def test_garbage_map_stats_do_not_make_every_copy_stale(make_node: Callable[..., Node]) -> None:
    """A MapStats of any content (a reset announced at version 2^64-1, say) lasts only until the next pull
    of the store's map: its answer's version bounds any reset; a real reset stays known."""
    from resight.render.follow import MapFollower
    from resight.v1 import map_pb2

    f = MapFollower(make_node())
    stats = st.one_of(
        g.parsed(map_pb2.MapStats),
        st.builds(map_pb2.MapStats, points=st.sampled_from([0, 1]), map_version=st.integers(0, 2**64 - 1)),
    )

    @settings(max_examples=100, deadline=None, database=None, derandomize=True)
    @given(st.lists(stats, max_size=4))
    def run(garbage: list[map_pb2.MapStats]) -> None:
        f.reset_version = -1
        f._on_stats(map_pb2.MapStats(points=5000, map_version=6), "k")
        f._on_stats(map_pb2.MapStats(points=0, map_version=7), "k")  # the store was reset at 7
        for m in garbage:
            f._on_stats(m, "k")
        f.pulled(PointMap(version=9))  # the store's answer to the follower's pull: its map is at version 9
        assert f.current(9) and f.map.version == 9
        assert not f.current(6)  # the real reset is still known: a copy from before it is not current

    run()
