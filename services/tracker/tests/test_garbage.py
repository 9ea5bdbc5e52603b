"""Garbage into the tracker's pipeline (issue 16, item 6): every input the service subscribes to —
hand-overs, drone video, drone state, commands sent and their acknowledgements, rover RGB-D frames — with
arbitrary content of the right type (hypothesis). Only ``ValueError`` naming the problem may come out;
after the garbage a valid hand-over still starts the track at the hand-over's pose, and a valid frame after
more garbage still gives a finite pose."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from resight import geometry, vehicles
from resight.testing import garbage as g
from resight.v1 import common_pb2, drone_pb2, tracker_pb2
from resight_tracker.pipeline import Outputs, TrackerConfig, TrackerPipeline
from resight_tracker.synthetic import PlaneScene
from resight_tracker.vo import RenderedView

W, H = 160, 120
INTR = geometry.intrinsics(W, H, 115.0, 115.0, (W - 1) / 2, (H - 1) / 2)
K = geometry.K_of(INTR)
SCENE = PlaneScene(seed=3)
T_BC = vehicles.T_body_camera()
T_WB = geometry.body_pose(0.2, 0.1, 0.9, 0.05)
RGB, _ = SCENE.render(T_WB @ T_BC, K, W, H)

FUZZ = settings(
    max_examples=15,
    deadline=None,
    database=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
Kind = drone_pb2.DroneCommand.Kind


def frame(stamp_ns: int, seq: int) -> drone_pb2.DroneVideoFrame:
    return drone_pb2.DroneVideoFrame(
        header=common_pb2.Header(stamp_ns=stamp_ns),
        drone_id="0",
        seq=seq,
        image=geometry.image_msg(RGB, "rgb8"),
        intrinsics=INTR,
    )


def handover(hid: str = "h1") -> tracker_pb2.Handover:
    return tracker_pb2.Handover(
        header=common_pb2.Header(stamp_ns=1),
        drone_id="0",
        handover_id=hid,
        T_world_body=geometry.T_to_pose(T_WB),
        covariance=list((np.eye(3) * 0.01**2).ravel()),
        yaw_var_rad2=1e-4,
    )


@st.composite
def video_frames(draw: st.DrawFn) -> drone_pb2.DroneVideoFrame:
    if draw(st.booleans()):
        return draw(g.parsed(drone_pb2.DroneVideoFrame))
    msg = frame(draw(st.integers(0, 2**63 - 1)), draw(st.integers(0, 2**64 - 1)))
    if draw(st.booleans()):
        msg.intrinsics.CopyFrom(draw(g.intrinsics()))
    if draw(st.booleans()):
        msg.image.CopyFrom(draw(g.images("rgb8", W, H)))
    if draw(st.booleans()):  # H.264 that is not
        msg.image.CopyFrom(common_pb2.Image(width=W, height=H, encoding="h264", data=draw(st.binary(max_size=300))))
        msg.keyframe = draw(st.booleans())
    return msg


@st.composite
def handovers(draw: st.DrawFn) -> tracker_pb2.Handover:
    if draw(st.booleans()):
        return draw(g.parsed(tracker_pb2.Handover))
    msg = handover(draw(st.text(max_size=6)))
    if draw(st.booleans()):
        msg.T_world_body.CopyFrom(draw(g.poses()))
    if draw(st.booleans()):
        del msg.covariance[:]
        msg.covariance.extend(draw(st.lists(g.weird_floats, max_size=12)))
    if draw(st.booleans()):
        msg.yaw_var_rad2 = draw(g.weird_floats)
    if draw(st.booleans()):
        msg.drone_id = draw(st.sampled_from(["", "1", "x"]))
    return msg


states = st.one_of(
    g.parsed(drone_pb2.DroneState),
    st.builds(
        drone_pb2.DroneState,
        roll_rad=g.weird_floats,
        pitch_rad=g.weird_floats,
        yaw_rad=g.weird_floats,
        flying=st.booleans(),
        stale=st.booleans(),
    ),
)
commands = st.one_of(
    g.parsed(drone_pb2.DroneCommand),
    st.builds(
        lambda kind, direction, d, a, x, y, z, rid, stamp: drone_pb2.DroneCommand(
            header=common_pb2.Header(stamp_ns=stamp),
            kind=kind,
            direction=direction,
            distance_m=d,
            angle_rad=a,
            target_m=common_pb2.Vec3(x=x, y=y, z=z),
            request_id=rid,
        ),
        st.integers(-5, 20) | st.sampled_from(list(Kind.values())),
        st.integers(-5, 10),
        g.weird_floats,
        g.weird_floats,
        g.weird_floats,
        g.weird_floats,
        g.weird_floats,
        st.sampled_from(["", "m1", "m2"]),
        st.integers(0, 2**63 - 1),
    ),
)
acks = st.one_of(
    g.parsed(drone_pb2.DroneCommandAck),
    st.builds(
        drone_pb2.DroneCommandAck,
        request_id=st.sampled_from(["", "m1", "m2", "never"]),
        kind=st.integers(-5, 20),
        sent=st.sampled_from(["", "forward 50", "x"]),
    ),
)


def inputs() -> st.SearchStrategy[tuple[str, object]]:
    return st.one_of(
        st.tuples(st.just("handover"), handovers()),
        st.tuples(st.just("video"), video_frames()),
        st.tuples(st.just("state"), states),
        st.tuples(st.just("cmd_sent"), commands),
        st.tuples(st.just("ack"), acks),
        st.tuples(st.just("rgbd"), g.rgbd_frames()),
    )


def feed(p: TrackerPipeline, what: str, msg: object) -> None:
    """One message to the pipeline method the service calls for it (service.py's subscriptions), and
    the renders it asks answered as the service's render thread answers them (a failed one: None)."""
    try:
        if what == "handover":
            assert isinstance(msg, tracker_pb2.Handover)
            out = p.on_handover(msg, "0")
        elif what == "video":
            assert isinstance(msg, drone_pb2.DroneVideoFrame)
            track = p.drone("0")
            img = track.decode(msg)
            out = track.on_video(msg, image=img) if img is not None else Outputs()
        elif what == "state":
            p.on_state("0", msg)  # type: ignore[arg-type]
            out = Outputs()
        elif what == "cmd_sent":
            p.on_cmd_sent("0", msg)  # type: ignore[arg-type]
            out = Outputs()
        elif what == "ack":
            p.on_ack("0", msg)  # type: ignore[arg-type]
            out = Outputs()
        else:
            out = p.fuse(msg, p.detect(msg))  # type: ignore[arg-type]
    except ValueError as exc:
        assert str(exc), f"{what}: a ValueError must name the problem"
        return
    answer(p, out)


def answer(p: TrackerPipeline, out: Outputs, rounds: int = 3) -> None:
    for _ in range(rounds):  # a failed render is asked again: a few rounds, as the render thread would
        asks, out = out.renders, Outputs()
        for ask in asks:
            out.extend(p.on_render(ask, view(ask.T_world_camera, ask.intrinsics)))


def view(T_world_camera: np.ndarray, intr: common_pb2.CameraIntrinsics) -> RenderedView | None:
    try:
        geometry.check_intrinsics(intr)
    except ValueError:
        return None
    if intr.width * intr.height > W * H * 4:
        return None
    rgb, depth = SCENE.render(T_world_camera, geometry.K_of(intr), intr.width, intr.height)
    return RenderedView(rgb, depth, T_world_camera)


@FUZZ
@given(st.lists(inputs(), max_size=5), st.lists(inputs(), max_size=5))
def test_garbage_into_every_tracker_input(before: list[tuple[str, object]], after: list[tuple[str, object]]) -> None:
    p = TrackerPipeline(TrackerConfig(seed=1))
    for what, msg in before:
        feed(p, what, msg)
    # a valid hand-over after the garbage starts the track at the hand-over's pose
    p.on_video("0", frame(10**9, 1))
    asks = [a for a in p.on_handover(handover("valid"), "0").renders if a.purpose == "handover"]
    assert len(asks) == 1
    out = p.on_render(asks[0], view(asks[0].T_world_camera, asks[0].intrinsics))
    assert out.poses and out.poses[0].handover_id == "valid"
    pos = out.poses[0].position_m
    assert (pos.x, pos.y, pos.z) == (T_WB[0, 3], T_WB[1, 3], T_WB[2, 3])
    for what, msg in after:
        if what != "handover":  # a plausible hand-over legitimately starts another track
            feed(p, what, msg)
    # a hand-over whose covariance is NaN would start a track whose every pose is NaN: refused
    bad = handover("nan")
    bad.covariance[0] = math.nan
    with pytest.raises(ValueError, match="covariance must be 9 finite values"):
        p.on_handover(bad, "0")
    # and a valid frame after more garbage still tracks: a finite pose
    out = p.on_video("0", frame(2 * 10**9, 2))
    est = out.poses[-1]
    assert all(math.isfinite(v) for v in (est.position_m.x, est.position_m.y, est.position_m.z, est.yaw_rad))
    assert all(math.isfinite(v) for v in est.covariance)
