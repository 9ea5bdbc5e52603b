"""The bridge against a real Foxglove client: a WebSocket speaking Foxglove's WebSocket protocol
(the ``websockets`` package, not foxglove-sdk's own code; foxglove-sdk names the protocol
``foxglove.sdk.v1``, the same protocol as ``foxglove.websocket.v1`` under its new name: the client offers
both, as the Foxglove app does) subscribes to channels and decodes the
messages with the schemas the server advertised (protobuf FileDescriptorSets, through a fresh
descriptor pool: the generated classes are never used to read them)."""

from __future__ import annotations

import base64
import contextlib
import json
import struct
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import Message
from resight import geometry
from resight.bus import keys
from resight.bus.node import Node
from resight.v1 import common_pb2, map_pb2, mission_pb2, rover_pb2
from resight_foxglove_bridge.service import FoxgloveBridgeService
from resight_foxglove_bridge.settings import FoxgloveSettings
from websockets.sync.client import ClientConnection, connect

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 0x01  # binary opcode: u8 opcode, u32 subscription id, u64 log time, payload


class FoxgloveClient:
    """The client side of the Foxglove WebSocket protocol, as much as the tests need."""

    def __init__(self, port: int) -> None:
        self._stack = contextlib.ExitStack()
        self.ws: ClientConnection = self._stack.enter_context(
            connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS)  # type: ignore[arg-type]
        )
        assert self.ws.subprotocol == "foxglove.sdk.v1"
        self.channels: dict[str, dict[str, Any]] = {}
        self.messages: list[tuple[int, int, bytes]] = []
        self.info: dict[str, Any] = {}
        self._next_sub = 1

    def pump(self, timeout_s: float = 0.1) -> None:
        """Read what arrived within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                frame = self.ws.recv(timeout=left)
            except TimeoutError:
                return
            if isinstance(frame, bytes):
                assert frame[0] == MESSAGE_DATA
                sub, t_ns = struct.unpack_from("<IQ", frame, 1)
                self.messages.append((sub, t_ns, frame[13:]))
                continue
            msg = json.loads(frame)
            if msg["op"] == "serverInfo":
                self.info = msg
            elif msg["op"] == "advertise":
                for ch in msg["channels"]:
                    self.channels[ch["topic"]] = ch

    def subscribe(self, topic: str) -> int:
        sub, self._next_sub = self._next_sub, self._next_sub + 1
        ch = self.channels[topic]
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": sub, "channelId": ch["id"]}]}))
        return sub

    def decoder(self, topic: str) -> type[Message]:
        """The message class of a channel, built from its advertised FileDescriptorSet only."""
        ch = self.channels[topic]
        assert ch["encoding"] == "protobuf" and ch["schemaEncoding"] == "protobuf"
        fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(ch["schema"]))
        pool = descriptor_pool.DescriptorPool()
        for f in fds.file:
            pool.Add(f)
        return message_factory.GetMessageClass(pool.FindMessageTypeByName(ch["schemaName"]))

    def close(self) -> None:
        self._stack.close()


def until(pred: Callable[[], bool], client: FoxgloveClient, act: Callable[[], None], timeout_s: float = 20.0) -> None:
    """Act (publish) and read until ``pred`` holds."""
    deadline = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < deadline, "timed out"
        act()
        client.pump(0.1)


@pytest.fixture
def bridge(make_node: Callable[..., Node]) -> Iterator[FoxgloveBridgeService]:
    settings = FoxgloveSettings(port=0, map_period_s=0.05, trajectory_hz=50.0, trajectory_spacing_m=0.0)
    svc = FoxgloveBridgeService(make_node(), settings)
    svc.start()
    yield svc
    svc.close()


def test_a_foxglove_client_decodes_a_rover_pose_and_its_companions(
    bridge: FoxgloveBridgeService, make_node: Callable[..., Node]
) -> None:
    rng = np.random.default_rng(7)
    pub = make_node().publisher(keys.rover_pose("0"), rover_pb2.RoverPose, sensor=False)
    xyz = rng.uniform(-3, 3, 3)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    stamp_ns = 1_765_800_000_123_456_789

    def pose(i: int) -> rover_pb2.RoverPose:
        return rover_pb2.RoverPose(
            header=common_pb2.Header(stamp_ns=stamp_ns + i, frame_id="world"),
            rover_id="0",
            T_world_base=common_pb2.Pose(
                position_m=geometry.vec3(xyz + [i, 0, 0]),
                orientation=common_pb2.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
            ),
        )

    client = FoxgloveClient(bridge.port)
    try:
        client.pump(0.2)
        assert client.info.get("name") == "resight"
        raw, companion = "resight/rover/0/pose", "resight/rover/0/pose/foxglove/pose"
        tf, line = raw + "/foxglove/tf", raw + "/foxglove/trajectory"
        until(lambda: {raw, companion, tf, line} <= client.channels.keys(), client, lambda: pub.put(pose(0)))
        assert client.channels[raw]["schemaName"] == "resight.v1.RoverPose"
        assert client.channels[companion]["schemaName"] == "foxglove.PoseInFrame"
        assert client.channels[tf]["schemaName"] == "foxglove.FrameTransform"
        subs = {client.subscribe(t): t for t in (raw, companion, tf, line)}
        got: dict[str, Message] = {}

        def collect() -> bool:
            for sub, _t, data in client.messages:
                topic = subs[sub]
                msg = client.decoder(topic).FromString(data)
                got[topic] = msg
            client.messages.clear()
            # the pose numbered 5 (x + 5): later than any sent before the subscription
            return all(t in got for t in subs.values()) and got[raw].header.stamp_ns == stamp_ns + 5  # type: ignore[attr-defined]

        until(collect, client, lambda: pub.put(pose(5)))
        r: Any = got[raw]
        assert r.rover_id == "0"
        assert r.T_world_base.position_m.x == pytest.approx(xyz[0] + 5)
        c: Any = got[companion]
        assert c.frame_id == "world"
        assert (c.timestamp.seconds, c.timestamp.nanos) == (1_765_800_000, 123_456_794)
        assert [c.pose.position.x, c.pose.position.y, c.pose.position.z] == pytest.approx(xyz + [5, 0, 0])
        assert [
            c.pose.orientation.x,
            c.pose.orientation.y,
            c.pose.orientation.z,
            c.pose.orientation.w,
        ] == pytest.approx(q)
        t: Any = got[tf]
        assert (t.parent_frame_id, t.child_frame_id) == ("world", "rover/0/base")
        assert [t.translation.x, t.translation.y, t.translation.z] == pytest.approx(xyz + [5, 0, 0])
        traj: Any = got[line]
        xs = [p.position.x for p in traj.poses]
        assert xs[0] == pytest.approx(xyz[0]) and xs[-1] == pytest.approx(xyz[0] + 5)  # oldest first
    finally:
        client.close()


def test_the_map_arrives_as_a_point_cloud_and_mission_status_as_itself(
    bridge: FoxgloveBridgeService, make_node: Callable[..., Node]
) -> None:
    rng = np.random.default_rng(11)
    pts = rng.uniform(-2, 2, (50, 3)).astype("<f4")
    rgb = rng.integers(0, 256, (50, 3), dtype=np.uint8)
    store = make_node()
    asked = threading.Event()

    def answer(q: map_pb2.MapQuery, _key: str) -> map_pb2.MapAnswer:
        asked.set()
        assert q.kind == map_pb2.MapQuery.KIND_REGION and q.max_points == 100_000
        return map_pb2.MapAnswer(points_xyz_f32=pts.tobytes(), colors_rgb8=rgb.tobytes(), count=len(pts))

    store.queryable(keys.MAP_QUERY, map_pb2.MapQuery, answer)
    stats = store.publisher(keys.MAP_STATS, map_pb2.MapStats, sensor=False)
    mission = store.publisher(keys.MISSION_STATUS, mission_pb2.MissionStatus, sensor=False)
    client = FoxgloveClient(bridge.port)
    try:
        cloud_topic, status_topic = "resight/map/foxglove/points", keys.MISSION_STATUS
        until(lambda: cloud_topic in client.channels, client, lambda: None)
        assert client.channels[cloud_topic]["schemaName"] == "foxglove.PointCloud"
        cloud_sub = client.subscribe(cloud_topic)

        def publish() -> None:
            stats.put(map_pb2.MapStats(map_version=3, points=50))
            mission.put(mission_pb2.MissionStatus(mission_id="m-42"))

        until(lambda: any(s == cloud_sub for s, _t, _d in client.messages), client, publish)
        assert asked.is_set()
        data = next(d for s, _t, d in client.messages if s == cloud_sub)
        cloud: Any = client.decoder(cloud_topic).FromString(data)
        assert cloud.frame_id == "world" and cloud.point_stride == 15
        assert [(f.name, f.offset) for f in cloud.fields] == [
            ("x", 0),
            ("y", 4),
            ("z", 8),
            ("red", 12),
            ("green", 13),
            ("blue", 14),
        ]
        packed = np.frombuffer(cloud.data, dtype=np.uint8).reshape(50, 15)
        np.testing.assert_array_equal(packed[:, :12].copy().view("<f4"), pts)
        np.testing.assert_array_equal(packed[:, 12:], rgb)
        # mission status: on its own key with the resight schema, as `resight record` stores it
        until(lambda: status_topic in client.channels, client, publish)
        assert client.channels[status_topic]["schemaName"] == "resight.v1.MissionStatus"
        sub = client.subscribe(status_topic)
        until(lambda: any(s == sub for s, _t, _d in client.messages), client, publish)
        status: Any = client.decoder(status_topic).FromString(next(d for s, _t, d in client.messages if s == sub))
        assert status.mission_id == "m-42"
    finally:
        client.close()


def test_a_camera_stream_is_on_the_bus_only_while_a_client_watches_it(
    bridge: FoxgloveBridgeService, make_node: Callable[..., Node]
) -> None:
    from resight.testing.bus import wait_until
    from resight.testing.garbage import valid_rgbd_frame

    key = keys.rover_rgbd("0")
    color = key + "/foxglove/color"
    pub = make_node().publisher(key, rover_pb2.RgbdFrame)
    frame = valid_rgbd_frame(width=8, height=6, depth_mm=1234, stamp_ns=77)
    frame.color.data = np.random.default_rng(3).integers(0, 256, 8 * 6 * 3, dtype=np.uint8).tobytes()
    client = FoxgloveClient(bridge.port)
    try:
        # advertised before any frame (the rover of the settings), and nobody on the bus takes them
        until(lambda: {key, color, key + "/foxglove/depth"} <= client.channels.keys(), client, lambda: None)
        assert client.channels[color]["schemaName"] == "foxglove.RawImage"
        assert not bridge.demand_subscribed(key) and not pub.matched()
        sub = client.subscribe(color)
        assert wait_until(pub.matched, 10.0)  # a client watches: the bridge subscribes
        until(lambda: any(s == sub for s, _t, _d in client.messages), client, lambda: pub.put(frame))
        img: Any = client.decoder(color).FromString(next(d for s, _t, d in client.messages if s == sub))
        assert (img.width, img.height, img.encoding) == (8, 6, frame.color.encoding)
        assert img.data == frame.color.data and (img.timestamp.seconds, img.timestamp.nanos) == (0, 77)
        client.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [sub]}))
        assert wait_until(lambda: not pub.matched(), 10.0)  # nobody watches: off the bus again
        assert not bridge.demand_subscribed(key)
    finally:
        client.close()


def test_a_taken_port_is_refused_naming_the_setting(
    bridge: FoxgloveBridgeService, make_node: Callable[..., Node]
) -> None:
    second = FoxgloveBridgeService(make_node(), FoxgloveSettings(port=bridge.port))
    with pytest.raises(RuntimeError, match=f"RESIGHT_FOXGLOVE_PORT 127.0.0.1:{bridge.port}: no Foxglove server there"):
        second.start()
    second.close()
