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
    req = render_pb2.RenderRequest(intrinsics=INTR, T_world_camera=[geometry.T_to_pose(np.eye(4))], want_depth=True)
    (view,) = svc._on_request(req, "k").views
    depth = np.frombuffer(view.depth.data, np.float32 if view.depth.encoding == "32FC1" else np.uint16)
    centre = depth.reshape(12, 16)[6, 8] / (1.0 if view.depth.encoding == "32FC1" else view.depth_scale)
    assert centre == pytest.approx(2.0, abs=0.02)
