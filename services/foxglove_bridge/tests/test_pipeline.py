"""The bridge's pure part: frames of pose keys, trajectories, the map cloud, what is derived from what."""

from __future__ import annotations

import numpy as np
import pytest
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from resight import geometry
from resight.bus import codec, keys
from resight.v1 import common_pb2, map_pb2, rover_pb2, sim_pb2
from resight_foxglove_bridge.pipeline import MAP_POINTS, BridgePipeline, Trajectory, child_frame, on_demand


def _pose(x: float) -> common_pb2.Pose:
    return common_pb2.Pose(position_m=geometry.vec3([x, 0.0, 0.0]), orientation=common_pb2.Quaternion(w=1.0))


def test_each_pose_key_places_its_own_frame() -> None:
    assert child_frame(keys.rover_pose("0")) == "rover/0/base"
    assert child_frame(keys.drone_pose("2")) == "drone/2/body"
    assert child_frame(keys.sim_truth("drone", "1")) == "truth/drone/1"


def test_a_trajectory_keeps_points_spacing_apart_and_the_newest_maxlen() -> None:
    t = Trajectory(maxlen=3, spacing_m=0.1)
    kept = [t.add(_pose(x)) for x in (0.0, 0.05, 0.1, 0.35, 0.4, 0.6)]
    assert kept == [True, False, True, True, False, True]
    assert [p.position_m.x for p in t.poses] == pytest.approx([0.1, 0.35, 0.6])


def test_poses_give_a_transform_and_a_trajectory_at_most_at_its_rate() -> None:
    pipe = BridgePipeline(trajectory_spacing_m=0.0, trajectory_period_ns=1_000)
    key = keys.sim_truth("rover", "0")
    enc = codec.encoding_text(sim_pb2.TruthPose)

    def truth(x: float) -> bytes:
        return sim_pb2.TruthPose(header=common_pb2.Header(stamp_ns=5), T_world_body=_pose(x)).SerializeToString()

    first = pipe.derived(key, enc, truth(1.0), t_ns=10_000)
    assert [o.topic for o in first] == [key + "/foxglove/pose", key + "/foxglove/tf", key + "/foxglove/trajectory"]
    tf = FrameTransform.FromString(first[1].payload)
    assert (tf.parent_frame_id, tf.child_frame_id, tf.translation.x) == ("world", "truth/rover/0", 1.0)
    again = pipe.derived(key, enc, truth(2.0), t_ns=10_500)  # within the trajectory's period: no line
    assert [o.topic.rsplit("/", 1)[1] for o in again] == ["pose", "tf"]
    later = pipe.derived(key, enc, truth(3.0), t_ns=11_000)
    line = PosesInFrame.FromString(later[-1].payload)
    assert [p.position.x for p in line.poses] == [1.0, 2.0, 3.0]


def test_a_malformed_payload_derives_nothing_and_is_named() -> None:
    pipe = BridgePipeline()
    key = keys.rover_pose("0")
    assert pipe.derived(key, codec.encoding_text(rover_pb2.RoverPose), b"\xff\xff\xff", t_ns=1) == []
    assert pipe.malformed == {key}


def test_the_map_cloud_packs_points_and_colours_and_refuses_a_broken_answer() -> None:
    rng = np.random.default_rng(5)
    pts = rng.normal(size=(7, 3)).astype("<f4")
    rgb = rng.integers(0, 256, (7, 3), dtype=np.uint8)
    out = BridgePipeline.map_cloud(map_pb2.MapAnswer(points_xyz_f32=pts.tobytes(), colors_rgb8=rgb.tobytes()), 9)
    assert out.topic == MAP_POINTS
    cloud = PointCloud.FromString(out.payload)
    packed = np.frombuffer(cloud.data, np.uint8).reshape(7, 15)
    np.testing.assert_array_equal(packed[:, :12].copy().view("<f4"), pts)
    np.testing.assert_array_equal(packed[:, 12:], rgb)
    with pytest.raises(ValueError, match="colours: 6 bytes for 7 points"):
        BridgePipeline.map_cloud(map_pb2.MapAnswer(points_xyz_f32=pts.tobytes(), colors_rgb8=b"\x00" * 6), 9)
    with pytest.raises(ValueError, match="map store: no map"):
        BridgePipeline.map_cloud(map_pb2.MapAnswer(error="no map"), 9)


def test_on_demand_streams_are_the_cameras_and_the_keyframes() -> None:
    assert [d.key for d in on_demand("3")] == [keys.rover_rgbd("3"), keys.rover_preview("3"), keys.sim_camera("3")]
    assert [t for t, _ in on_demand("3")[1].companions] == [
        keys.rover_preview("3") + "/foxglove/color",
        keys.rover_preview("3") + "/foxglove/depth",
    ]
    assert [d.key for d in on_demand(None)] == [keys.MAP_KEYFRAME]


def test_mission_transitions_become_log_lines_once_each() -> None:
    from foxglove_schemas_protobuf.Log_pb2 import Log
    from resight.v1 import mission_pb2

    pipe = BridgePipeline()
    enc = codec.encoding_text(mission_pb2.MissionStatus)
    t1 = mission_pb2.MissionTransition(stamp_ns=10, from_state="IDLE", to_state="PREFLIGHT", reason="operator")
    t2 = mission_pb2.MissionTransition(stamp_ns=20, from_state="PREFLIGHT", to_state="FAILED", reason="no seat")
    first = mission_pb2.MissionStatus(drone_id="1", history=[t1]).SerializeToString()
    second = mission_pb2.MissionStatus(drone_id="1", history=[t1, t2]).SerializeToString()
    logs = [Log.FromString(o.payload) for o in pipe.derived(keys.MISSION_STATUS, enc, first, t_ns=1)]
    assert [(g.message, g.name, g.level) for g in logs] == [
        ("IDLE -> PREFLIGHT: operator", "mission/1", Log.Level.INFO)
    ]
    assert pipe.derived(keys.MISSION_STATUS, enc, first, t_ns=2) == []  # the 1 Hz repeat: nothing new
    again = pipe.derived(keys.MISSION_STATUS, enc, second, t_ns=3)
    assert [o.topic for o in again] == [keys.MISSION_STATUS + "/foxglove/log"]
    g = Log.FromString(again[0].payload)
    assert (g.message, g.level, g.timestamp.nanos) == ("PREFLIGHT -> FAILED: no seat", Log.Level.WARNING, 20)
