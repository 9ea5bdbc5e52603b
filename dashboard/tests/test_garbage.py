"""Garbage into the dashboard's bus inputs (issue 16, item 6): every stream the bridge subscribes to —
drone state, tracked pose, link, rover pose, odometry, detection, truth, map stats, mission status, health,
the rover preview and the drone video — with arbitrary content of the right type (hypothesis). Nothing
but ``ValueError`` comes out of a handler, the panels stay buildable, and a valid rover pose after the
garbage is shown where it is."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from google.protobuf.message import Message
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from resight import geometry
from resight.bus import keys
from resight.bus.node import Node
from resight.testing import garbage as g
from resight.v1 import drone_pb2, health_pb2, map_pb2, mission_pb2, rover_pb2, sim_pb2, tracker_pb2
from resight_dashboard.bridge import Bridge
from resight_dashboard.hub import Hub
from resight_dashboard.settings import DashboardSettings

STREAMS: list[tuple[str, type[Message], str]] = [
    (keys.drone_state("0"), drone_pb2.DroneState, "_on_drone_state"),
    (keys.drone_pose("0"), tracker_pb2.TrackedPose, "_on_tracked"),
    (keys.drone_link("0"), drone_pb2.DroneLinkStatus, "_on_vehicle_json"),
    (keys.rover_pose("0"), rover_pb2.RoverPose, "_on_rover_pose"),
    (keys.rover_odom("0"), rover_pb2.WheelOdometry, "_on_odom"),
    (keys.rover_detection("0"), tracker_pb2.DroneDetection, "_on_vehicle_json"),
    (keys.sim_truth("drone", "0"), sim_pb2.TruthPose, "_on_truth"),
    (keys.MAP_STATS, map_pb2.MapStats, "_on_map_stats"),
    (keys.MISSION_STATUS, mission_pb2.MissionStatus, "_on_mission"),
    (keys.health("tracker", "0"), health_pb2.ServiceHealth, "_on_health"),
    (keys.rover_preview("0"), rover_pb2.RgbdFrame, "_on_rgbd"),
    (keys.drone_video("0"), drone_pb2.DroneVideoFrame, "_on_video"),
]


def targeted(msg_type: type[Message]) -> st.SearchStrategy[Message]:
    """The targeted garbage of each type (beside parsed random bytes)."""
    if msg_type is rover_pb2.RgbdFrame:
        return g.rgbd_frames()  # type: ignore[return-value]
    if msg_type is drone_pb2.DroneVideoFrame:
        return st.builds(
            lambda img, h264, seq, key: drone_pb2.DroneVideoFrame(
                image=img if not h264 else type(img)(encoding="h264", data=img.data, width=96, height=72),
                seq=seq,
                keyframe=key,
            ),
            g.images("jpeg", 8, 6),
            st.booleans(),
            st.integers(0, 2**64 - 1),
            st.booleans(),
        )
    if msg_type is tracker_pb2.TrackedPose:
        return st.builds(
            tracker_pb2.TrackedPose,
            covariance=st.lists(g.weird_floats, max_size=10),
            yaw_rad=g.weird_floats,
            T_world_body=g.poses(),
        )
    if msg_type in (rover_pb2.RoverPose, rover_pb2.WheelOdometry):
        return st.builds(msg_type, T_world_base=g.poses())
    if msg_type is sim_pb2.TruthPose:
        return st.builds(msg_type, T_world_body=g.poses())
    return g.parsed(msg_type)


inputs = st.sampled_from(range(len(STREAMS))).flatmap(
    lambda i: st.tuples(st.just(i), st.one_of(g.parsed(STREAMS[i][1]), targeted(STREAMS[i][1])))
)


def test_garbage_into_every_dashboard_input(make_node: Callable[..., Node]) -> None:
    node = make_node()
    bridge = Bridge(node, DashboardSettings(), Hub(None))

    def feed(i: int, msg: Message) -> None:
        key, _type, handler = STREAMS[i]
        try:
            getattr(bridge, handler)(msg, node.key(key))
        except ValueError as exc:
            assert str(exc)

    @settings(
        max_examples=80, deadline=None, database=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
    )
    @given(st.lists(inputs, min_size=1, max_size=6))
    def run(batch: list[tuple[int, Message]]) -> None:
        for i, msg in batch:
            feed(i, msg)
        panels: dict[str, Any] = bridge.telemetry()  # what the page's API returns: buildable
        assert isinstance(panels, dict)
        for name, points in bridge.trajectories().items():  # drawn on the page: finite, or JSON refuses them
            assert all(math.isfinite(x) and math.isfinite(y) for x, y in points), name

    run()
    T = geometry.make_T(geometry.rot_z(0.5), (1.0, 2.0, 0.0))
    bridge._on_rover_pose(
        rover_pb2.RoverPose(rover_id="0", T_world_base=geometry.T_to_pose(T)), node.key(keys.rover_pose("0"))
    )
    pose = bridge.telemetry()["rover/0/pose"]
    assert (pose["x_m"], pose["y_m"], pose["yaw_rad"]) == (pytest.approx(1.0), pytest.approx(2.0), pytest.approx(0.5))
    assert all(math.isfinite(x) and math.isfinite(y) for x, y in bridge.trajectories()["rover/0/estimate"])
    assert np.isfinite(pose["x_m"])
