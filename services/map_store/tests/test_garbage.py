"""Garbage into the map store's pipeline (issue 16, item 6): keyframes, queries, corrections and resets of
the right type with arbitrary content (hypothesis). A keyframe is stored or refused with an ack naming
why, never an exception; a query is answered or refused with ``ValueError``; a correction applies or is
ignored; nothing that is refused reaches the database or the map, and a valid keyframe after the
garbage is stored and fused where its pose puts it."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from resight.geometry import T_to_pose, image_msg, intrinsics, make_T
from resight.testing import garbage as g
from resight.v1 import common_pb2, map_pb2
from resight_map_store.db import KeyframeDb
from resight_map_store.mapping import MapBuilder
from resight_map_store.pipeline import MapStorePipeline

INTR = intrinsics(16, 12, 14.0, 14.0, 7.5, 5.5)
FUZZ = settings(
    max_examples=20,
    deadline=None,
    database=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


def keyframe(kid: str, x: float = 0.0, depth_m: float = 2.0) -> map_pb2.MapKeyframe:
    """A rover keyframe facing +z at a wall ``depth_m`` away, from (x, 0, 0)."""
    rgb = np.random.default_rng(0).integers(0, 255, (12, 16, 3), dtype=np.uint8)
    return map_pb2.MapKeyframe(
        header=common_pb2.Header(stamp_ns=1, frame_id="world"),
        keyframe_id=kid,
        vehicle_id="rover/0",
        source=map_pb2.MapKeyframe.SOURCE_ROVER,
        T_world_camera=T_to_pose(make_T(np.eye(3), (x, 0.0, 0.0))),
        intrinsics=INTR,
        color=image_msg(rgb, "rgb8"),
        depth=image_msg(np.full((12, 16), int(depth_m * 1000), np.uint16), "16UC1"),
        depth_scale=1000.0,
    )


@st.composite
def keyframes(draw: st.DrawFn) -> map_pb2.MapKeyframe:
    if draw(st.booleans()):
        return draw(g.parsed(map_pb2.MapKeyframe))
    kf = keyframe(draw(st.sampled_from(["", "k", "bad/id", "x" * 300])))
    if draw(st.booleans()):
        kf.intrinsics.CopyFrom(draw(g.intrinsics()))
    if draw(st.booleans()):
        kf.color.CopyFrom(draw(g.images("rgb8", 16, 12)))
    if draw(st.booleans()):
        kf.depth.CopyFrom(draw(g.images("16UC1", 16, 12)))
    if draw(st.booleans()):
        kf.depth_scale = draw(g.weird_floats)
    if draw(st.booleans()):
        kf.T_world_camera.CopyFrom(draw(g.poses()))
    if draw(st.booleans()):
        kf.source = draw(st.integers(-2, 9))
    return kf


queries = st.one_of(
    g.parsed(map_pb2.MapQuery),
    st.builds(
        lambda kind, intr, pose, lo, hi, n: map_pb2.MapQuery(
            kind=kind,
            intrinsics=intr,
            T_world_camera=pose,
            min_corner_m=common_pb2.Vec3(x=lo, y=lo, z=lo),
            max_corner_m=common_pb2.Vec3(x=hi, y=hi, z=hi),
            max_points=n,
        ),
        st.integers(-2, 9),
        g.intrinsics().filter(lambda i: i.width * i.height <= 64 * 64),  # huge accepted sizes: see the report
        g.poses(),
        g.weird_floats,
        g.weird_floats,
        st.integers(0, 2**32 - 1),
    ),
)
corrections = st.one_of(
    g.parsed(map_pb2.PoseCorrection),
    st.builds(
        lambda ids, poses: map_pb2.PoseCorrection(keyframe_ids=ids, T_world_camera=poses),
        st.lists(st.sampled_from(["stored", "k", "", "nope"]), max_size=3),
        st.lists(g.poses(), max_size=3),
    ),
)


def test_garbage_into_every_map_store_input(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="resight_map_store")
    db = KeyframeDb(tmp_path / "map.db")
    builder = MapBuilder()
    P = MapStorePipeline(db, builder)
    ack, decoded = P.keyframe(keyframe("stored"))
    assert ack.stored and decoded is not None
    P.add(decoded)
    refused = 0

    @FUZZ
    @given(keyframes(), queries, corrections)
    def run(kf: map_pb2.MapKeyframe, q: map_pb2.MapQuery, corr: map_pb2.PoseCorrection) -> None:
        nonlocal refused
        n = db.count()
        ack, decoded = P.keyframe(kf)
        assert ack.stored != bool(ack.error), ack  # stored, or refused naming why
        if not ack.stored:
            refused += 1
            assert db.count() == n  # nothing refused reaches the log
        elif decoded is not None:
            assert np.all(np.isfinite(decoded.depth_m)) if decoded.depth_m is not None else True
            P.add(decoded)
        try:
            ans = builder.answer(q)
        except ValueError as exc:
            assert str(exc)
        else:
            assert ans.stats.points == len(builder.map)
        if P.correction(corr):
            P.rebuild()
        assert np.all(np.isfinite(builder.map.points)) if len(builder.map) else True

    run()
    assert refused >= 10
    # warned once per kind, however many came
    kinds = [r.getMessage().split(":", 1)[0] for r in caplog.records]
    assert "keyframe refused" in kinds and len(kinds) == len(set(kinds)), kinds
    assert P.refused["keyframe refused"] == refused
    # a visible-points query at 8192 x 8192 (the intrinsics' check lets it through): refused, not rendered
    huge = map_pb2.MapQuery(
        kind=map_pb2.MapQuery.KIND_VISIBLE_POINTS,
        intrinsics=intrinsics(8192, 8192, 5000.0, 5000.0, 4095.5, 4095.5),
        T_world_camera=T_to_pose(np.eye(4)),
    )
    with pytest.raises(ValueError, match="at most 16000000 pixels"):
        builder.answer(huge)
    # a valid keyframe after the garbage: stored, and its wall 2 m in front of the camera at x = 5
    ack, decoded = P.keyframe(keyframe("after", x=5.0))
    assert ack.stored and decoded is not None
    P.add(decoded)
    lo, hi = np.array([4.0, -1.0, 1.9]), np.array([6.0, 1.0, 2.1])
    idx = builder.map.region(lo, hi)
    assert idx.size > 0 and np.allclose(builder.map.points[idx][:, 2], 2.0, atol=0.02)
