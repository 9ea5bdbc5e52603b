"""Garbage into the mission's pipeline (issue 16, item 6): every input the service subscribes to or
answers — drone state, tracked pose, rover pose, detection, map stats, operator commands, drone_link's
acknowledgements and video frames — with arbitrary content of the right type (hypothesis), at any point of
a mission. Only ``ValueError`` naming the problem may come out of an input; the machine's steps never
raise (the service's loop would stop); and valid input after the garbage is still read as it should be
(the deck where the rover's pose puts it, the drone where its pose puts it)."""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np
import pytest
import zenoh
from google.protobuf.message import Message
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from resight import geometry
from resight.bus import codec, keys
from resight.bus.node import Counter, Node
from resight.testing import garbage as g
from resight.testing.bus import wait_until
from resight.v1 import common_pb2, drone_pb2, map_pb2, mission_pb2, rover_pb2, tracker_pb2
from resight_mission.machine import MissionConfig, State, Waypoint
from resight_mission.pipeline import MissionPipeline, MissionSetup
from resight_mission.service import MissionService
from resight_mission.settings import MissionSettings

FUZZ = settings(
    max_examples=60,
    deadline=None,
    database=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
DT = 0.1

states = st.one_of(
    g.parsed(drone_pb2.DroneState),
    st.builds(
        drone_pb2.DroneState,
        flying=st.booleans(),
        stale=st.booleans(),
        tof_m=g.weird_floats,
        battery_pct=g.weird_floats,
        height_m=g.weird_floats,
    ),
)
poses = st.one_of(
    g.parsed(tracker_pb2.TrackedPose),
    st.builds(
        lambda x, y, z, yaw, cov, lost, body, hid: tracker_pb2.TrackedPose(
            drone_id="0",
            position_m=common_pb2.Vec3(x=x, y=y, z=z),
            yaw_rad=yaw,
            covariance=cov,
            lost=lost,
            T_world_body=body,
            handover_id=hid,
        ),
        g.weird_floats,
        g.weird_floats,
        g.weird_floats,
        g.weird_floats,
        st.lists(g.weird_floats, max_size=12),
        st.booleans(),
        g.poses(),
        st.sampled_from(["", "h"]),
    ),
)
rovers = st.one_of(
    g.parsed(rover_pb2.RoverPose), st.builds(rover_pb2.RoverPose, rover_id=st.just("0"), T_world_base=g.poses())
)
detections = st.one_of(
    g.parsed(tracker_pb2.DroneDetection), st.builds(tracker_pb2.DroneDetection, detected=st.booleans())
)
stats = g.parsed(map_pb2.MapStats)
commands = st.one_of(
    g.parsed(mission_pb2.MissionCommand),
    st.builds(
        mission_pb2.MissionCommand,
        kind=st.integers(-3, 12),
        drone_ids=st.lists(st.sampled_from(["0", "1", ""]), max_size=2),
        request_id=st.text(max_size=4),
    ),
)
acks = st.one_of(
    g.parsed(drone_pb2.DroneCommandAck),
    st.builds(drone_pb2.DroneCommandAck, outcome=st.integers(-3, 12), error=st.text(max_size=8)),
)
videos = st.one_of(g.parsed(drone_pb2.DroneVideoFrame), st.builds(drone_pb2.DroneVideoFrame, image=g.images("rgb8")))

inputs = st.one_of(
    st.tuples(st.just("state"), states),
    st.tuples(st.just("pose"), poses),
    st.tuples(st.just("rover"), rovers),
    st.tuples(st.just("detection"), detections),
    st.tuples(st.just("stats"), stats),
    st.tuples(st.just("command"), commands),
    st.tuples(st.just("ack"), acks),
    st.tuples(st.just("video"), videos),
)


def feed(P: MissionPipeline, what: str, msg: object, now: float) -> None:
    """One message to the pipeline method the service calls for it."""
    try:
        if what == "state":
            P.on_state(msg, now)  # type: ignore[arg-type]
        elif what == "pose":
            P.on_pose(msg, now)  # type: ignore[arg-type]
        elif what == "rover":
            P.on_rover(msg)  # type: ignore[arg-type]
        elif what == "detection":
            P.on_detection(msg, now)  # type: ignore[arg-type]
        elif what == "stats":
            P.on_stats(msg)  # type: ignore[arg-type]
        elif what == "command":
            ack = P.command(msg, now)  # type: ignore[arg-type]
            assert ack.accepted or ack.error
        elif what == "ack":  # answered on the service's command thread: nothing may come out
            P.command_acked(msg)  # type: ignore[arg-type]
            assert not P.busy
            return
        else:
            P.on_video(msg)  # type: ignore[arg-type]
    except ValueError as exc:
        assert str(exc), f"{what}: a ValueError must name the problem"


def pipeline(in_flight: bool) -> MissionPipeline:
    P = MissionPipeline(MissionConfig(), MissionSetup())
    if in_flight:  # out exploring towards a far waypoint: every step sends a go
        P.machine.state = State.EXPLORE
        P.machine._plan = [Waypoint(3.0, 0.0, 1.2, 0.0)]
    return P


@FUZZ
@given(st.booleans(), st.lists(inputs, max_size=8))
def test_garbage_into_every_mission_input(in_flight: bool, garbage: list[tuple[str, object]]) -> None:
    P = pipeline(in_flight)
    t = 0.0
    for what, msg in garbage:
        feed(P, what, msg, t)
        P.step(t)  # the service's loop: it must never raise
        P.status(1)
        P.snapshot()
        if P.busy:
            P.command_done("ok")
        t += DT
    # a valid rover pose after the garbage puts the deck where it says
    T = geometry.make_T(geometry.rot_z(0.5), (1.0, 2.0, 0.0))
    P.on_rover(rover_pb2.RoverPose(rover_id="0", T_world_base=geometry.T_to_pose(T)))
    deck, yaw = P.deck()
    assert deck == pytest.approx((T @ P.setup.T_base_deck)[:3, 3]) and yaw == pytest.approx(0.5)
    # and a valid pose and state: the machine observes the drone there
    P.on_state(drone_pb2.DroneState(drone_id="0", flying=True, tof_m=1.0, battery_pct=80.0), t)
    P.on_pose(
        tracker_pb2.TrackedPose(
            drone_id="0",
            position_m=geometry.vec3(np.array([0.5, -0.25, 1.2])),
            yaw_rad=0.1,
            covariance=[float(v) for v in (np.eye(3) * 0.01**2).ravel()],
        ),
        t,
    )
    obs = P.observe(t, consume=False)
    assert obs.position_m is not None and tuple(obs.position_m) == (0.5, -0.25, 1.2)
    assert obs.sigma_m == pytest.approx(0.01, rel=1e-6) and not obs.tracking_lost
    P.step(t)


def test_a_command_kind_of_no_name_is_logged_by_its_number() -> None:
    from resight_mission.service import kind_name

    assert kind_name(mission_pb2.MissionCommand.KIND_START) == "KIND_START" and kind_name(99) == "kind 99"


def test_garbage_on_the_live_services_keys_is_counted_and_warned_once_per_key(
    make_node: Callable[..., Node], caplog: pytest.LogCaptureFixture
) -> None:
    """The whole chain on a real router: the service's handler refuses a rover pose that is no pose
    (ValueError), a DroneState key gets a payload of another type; each is counted in its key's
    ``rejected`` and warned once, however many come, and a valid rover pose after them is the one read."""
    caplog.set_level(logging.WARNING, logger="resight.bus.node")
    svc = MissionService(make_node(), MissionSettings(rate_hz=20.0))
    svc.start()
    pub = make_node()
    try:
        rover_key, state_key = pub.key(keys.rover_pose("0")), pub.key(keys.drone_state("0"))
        bad_pose = rover_pb2.RoverPose(rover_id="0", T_world_base=common_pb2.Pose())  # a zero quaternion
        wrong = map_pb2.MapStats(points=3)
        good = geometry.make_T(np.eye(3), (0.5, 0.25, 0.0))

        def counter(key: str) -> Counter:
            return next(c for c in svc.node.counters() if c.key == key and not c.outgoing)

        def put(key: str, msg: Message) -> None:
            data, enc = codec.encode(msg)
            pub.session.put(key, data, encoding=enc, congestion_control=zenoh.CongestionControl.BLOCK)

        def valid_seen() -> bool:
            put(rover_key, rover_pb2.RoverPose(rover_id="0", T_world_base=geometry.T_to_pose(good)))
            with svc._lock:
                return svc.pipeline.latest.rover is not None

        assert wait_until(valid_seen)  # the subscriber is matched
        rover, state = counter(rover_key), counter(state_key)
        assert rover.channel is not None and state.channel is not None
        r0, s0 = rover.rejected, state.rejected
        # a sensor stream keeps only the newest (RingChannel(1)): each bad one is sent once the one
        # before it was taken, so none is dropped unseen and every one is counted
        for i in range(1, 6):
            put(rover_key, bad_pose)
            assert wait_until(lambda i=i: rover.rejected - r0 == i), (rover.rejected - r0, i)
            put(state_key, wrong)
            assert wait_until(lambda i=i: state.rejected - s0 == i), (state.rejected - s0, i)
        moved = geometry.make_T(np.eye(3), (1.5, -0.5, 0.0))
        put(rover_key, rover_pb2.RoverPose(rover_id="0", T_world_base=geometry.T_to_pose(moved)))
        want = (moved @ svc.pipeline.setup.T_base_deck)[:3, 3]
        assert wait_until(lambda: np.allclose(svc.pipeline.deck()[0], want))  # the valid one after is read
        assert (rover.rejected - r0, state.rejected - s0) == (5, 5)
        with svc._lock:
            deck, _ = svc.pipeline.deck()
        assert deck == pytest.approx((moved @ svc.pipeline.setup.T_base_deck)[:3, 3])
    finally:
        svc.close()
    warned = [r.getMessage() for r in caplog.records if rover_key in r.getMessage() or state_key in r.getMessage()]
    assert len([w for w in warned if rover_key in w and "refused: pose has a zero quaternion" in w]) == 1, warned
    assert len([w for w in warned if state_key in w and "schema mismatch" in w]) == 1, warned
    assert len(warned) == 2, warned
