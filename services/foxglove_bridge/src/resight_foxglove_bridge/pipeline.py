"""What the bridge sends Foxglove for each bus sample: plain messages in, ``Outgoing`` out, no bus.

The channels are those of ``resight record`` (`services/recorder`): every protobuf sample on its key
with its resight schema, and the Foxglove companions of :mod:`resight.foxglove` on
``<key>/foxglove/<suffix>``. Live only, from the poses' history and the map store:

- ``RoverPose``, ``TrackedPose``, ``TruthPose`` on ``<key>``: ``<key>/foxglove/tf``
  (``foxglove.FrameTransform`` world → the vehicle's frame) and ``<key>/foxglove/trajectory``
  (``foxglove.PosesInFrame``, the last poses, oldest first);
- ``MissionStatus``: ``resight/mission/status/foxglove/log`` (``foxglove.Log``, one per transition with its
  reason, named ``mission/<drone>``; WARNING for FAILED and ABORTED), for Foxglove's Log panel;
- the map store's ``MapAnswer`` (asked when ``MapStats.map_version`` changes):
  ``resight/map/foxglove/points`` (``foxglove.PointCloud``: x, y, z float32, red, green, blue uint8).

The camera streams and keyframes (:func:`on_demand`) are advertised from the start, with their
companions, and bridged only while a client subscribes to one of their channels.

Frames: ``world`` (the poses' header frame) and one child per pose key: ``rover/<id>/base``,
``drone/<id>/body``, ``truth/<kind>/<id>`` for the simulator's truth.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from google.protobuf.message import DecodeError, Message
from google.protobuf.timestamp_pb2 import Timestamp
from resight import foxglove
from resight.bus import codec, keys
from resight.v1 import common_pb2, map_pb2, mission_pb2, rover_pb2, sim_pb2, tracker_pb2

MAP_POINTS = foxglove.derived_topic(keys.MAP_STATS.rsplit("/", 1)[0], "points")  # resight/map/foxglove/points
HEALTH_ROOT = keys.HEALTH_ALL.removesuffix("**")
# the companions that copy whole images: computed only while a client watches one of them
IMAGE_SCHEMAS = frozenset({"resight.v1.RgbdFrame", "resight.v1.DroneVideoFrame"})
POSE_SCHEMAS: dict[str, tuple[type[Message], str]] = {
    "resight.v1.RoverPose": (rover_pb2.RoverPose, "T_world_base"),
    "resight.v1.TrackedPose": (tracker_pb2.TrackedPose, "T_world_body"),
    "resight.v1.TruthPose": (sim_pb2.TruthPose, "T_world_body"),
}


@dataclass(frozen=True)
class Outgoing:
    topic: str
    cls: type[Message]  # the schema
    payload: bytes


@dataclass(frozen=True)
class Demand:
    """A stream bridged only while watched: its key, its schema, its companions' topics and schemas."""

    key: str
    cls: type[Message]
    companions: tuple[tuple[str, type[Message]], ...] = ()


def on_demand(rover_id: str | None) -> list[Demand]:
    """The streams of rover ``rover_id`` bridged on demand (``None``: those of no rover, the keyframes)."""
    if rover_id is None:
        return [Demand(keys.MAP_KEYFRAME, map_pb2.MapKeyframe)]

    def images(key: str, cls: type[Message]) -> Demand:
        return Demand(
            key, rover_pb2.RgbdFrame, tuple((foxglove.derived_topic(key, s), cls) for s in ("color", "depth"))
        )

    return [
        images(keys.rover_rgbd(rover_id), RawImage),  # rgb8 and 16UC1 as they are
        images(keys.rover_preview(rover_id), CompressedImage),  # the preview's JPEG and PNG
        images(keys.sim_camera(rover_id), RawImage),
    ]


def child_frame(key: str) -> str:
    """The Foxglove frame a pose key places: ``resight/rover/0/pose`` → ``rover/0/base``."""
    try:
        kind, vid, _topic = keys.parse_vehicle(key)
        return f"{kind}/{vid}/{'base' if kind == 'rover' else 'body'}"
    except keys.KeyError_:
        pass
    try:
        kind, vid = keys.parse_truth(key)
        return f"truth/{kind}/{vid}"
    except keys.KeyError_:
        return key.removeprefix(f"{keys.ROOT}/")


@dataclass
class Trajectory:
    """The last ``maxlen`` positions at least ``spacing_m`` apart (a vehicle standing still adds none)."""

    maxlen: int
    spacing_m: float
    poses: deque[common_pb2.Pose] = field(init=False)

    def __post_init__(self) -> None:
        self.poses = deque(maxlen=self.maxlen)

    def add(self, pose: common_pb2.Pose) -> bool:
        if self.poses:
            a, b = self.poses[-1].position_m, pose.position_m
            if math.dist((a.x, a.y, a.z), (b.x, b.y, b.z)) < self.spacing_m:
                return False
        kept = common_pb2.Pose()
        kept.CopyFrom(pose)
        self.poses.append(kept)
        return True


class BridgePipeline:
    """Turns bus samples into Foxglove messages. One thread calls it (not thread-safe)."""

    def __init__(
        self,
        *,
        trajectory_points: int = 2000,
        trajectory_spacing_m: float = 0.02,
        trajectory_period_ns: int = 500_000_000,
        with_health: bool = False,
    ) -> None:
        self.trajectory_points, self.trajectory_spacing_m = trajectory_points, trajectory_spacing_m
        self.trajectory_period_ns = trajectory_period_ns
        self.with_health = with_health
        self._traj: dict[str, Trajectory] = {}
        self._traj_sent_ns: dict[str, int] = {}
        self.malformed: set[str] = set()  # keys whose payload did not parse as its schema (once each)
        self._logged_ns: dict[str, int] = {}  # drone → stamp of the last mission transition logged

    def raw(self, key: str, encoding: str) -> type[Message] | None:
        """The schema of a sample as it crossed the bus (None: not protobuf, not bridged)."""
        if not self.with_health and key.startswith(HEALTH_ROOT):
            return None
        schema = codec.schema_of(encoding)
        if schema is None:
            return None
        try:
            return codec.message_class(schema)
        except codec.DecodeError:
            return None

    def derived(self, key: str, encoding: str, data: bytes, t_ns: int, *, images: bool = True) -> list[Outgoing]:
        """The Foxglove messages derived from one sample (``images=False``: skip the image companions)."""
        schema = codec.schema_of(encoding)
        if schema is None:
            return []
        out: list[Outgoing] = []
        try:
            if schema in foxglove.CONVERTERS and (images or schema not in IMAGE_SCHEMAS):
                for suffix, msg in foxglove.companions(schema, data):
                    out.append(Outgoing(foxglove.derived_topic(key, suffix), type(msg), msg.SerializeToString()))
            if schema in POSE_SCHEMAS:
                out += self._pose(key, schema, data, t_ns)
            if schema == "resight.v1.MissionStatus":
                out += self._transitions(key, mission_pb2.MissionStatus.FromString(data))
        except DecodeError:
            self.malformed.add(key)
            return []
        return out

    def _pose(self, key: str, schema: str, data: bytes, t_ns: int) -> list[Outgoing]:
        cls, field_name = POSE_SCHEMAS[schema]
        msg = cls.FromString(data)
        pose: common_pb2.Pose = getattr(msg, field_name)
        header: common_pb2.Header = getattr(msg, "header")  # noqa: B009 - every pose message has one
        tf = foxglove.frame_transform(pose, header, child_frame(key))
        out = [Outgoing(foxglove.derived_topic(key, "tf"), type(tf), tf.SerializeToString())]
        traj = self._traj.get(key)
        if traj is None:
            traj = self._traj[key] = Trajectory(self.trajectory_points, self.trajectory_spacing_m)
        traj.add(pose)
        last = self._traj_sent_ns.get(key)
        if last is None or t_ns - last >= self.trajectory_period_ns:
            self._traj_sent_ns[key] = t_ns
            line = foxglove.poses_in_frame(
                [foxglove.fox_pose(p) for p in traj.poses], header.stamp_ns or t_ns, header.frame_id or "world"
            )
            out.append(Outgoing(foxglove.derived_topic(key, "trajectory"), type(line), line.SerializeToString()))
        return out

    def _transitions(self, key: str, status: mission_pb2.MissionStatus) -> list[Outgoing]:
        """The transitions not logged yet, each a foxglove.Log (the status repeats its history)."""
        drone = status.drone_id or "0"
        last = self._logged_ns.get(drone, -1)
        out = []
        for t in status.history:
            if t.stamp_ns <= last:
                continue
            last = t.stamp_ns
            bad = t.to_state in ("FAILED", "ABORTED")
            msg = Log(
                timestamp=Timestamp(seconds=t.stamp_ns // 1_000_000_000, nanos=t.stamp_ns % 1_000_000_000),
                level=Log.Level.WARNING if bad else Log.Level.INFO,
                message=f"{t.from_state or '-'} -> {t.to_state}: {t.reason}",
                name=f"mission/{t.drone_id or drone}",
            )
            out.append(Outgoing(foxglove.derived_topic(key, "log"), Log, msg.SerializeToString()))
        self._logged_ns[drone] = last
        return out

    @staticmethod
    def map_cloud(answer: map_pb2.MapAnswer, t_ns: int) -> Outgoing:
        """The map store's answer as a point cloud in the world frame; ValueError when it is broken."""
        if answer.error:
            raise ValueError(f"map store: {answer.error}")
        cloud = foxglove.point_cloud(answer.points_xyz_f32, answer.colors_rgb8, t_ns, "world")
        return Outgoing(MAP_POINTS, type(cloud), cloud.SerializeToString())
