"""The live Foxglove WebSocket server: bus samples → :class:`BridgePipeline` → Foxglove channels.

Zenoh's callbacks only hand raw samples to a ring (the oldest is dropped when the bridge falls
behind: a live view wants the newest); the bridge's thread strips the test key prefix, advertises a
channel the first time a topic appears (its schema a protobuf FileDescriptorSet) and logs the
message. Image companions are built only while a client subscribes to one of them. A second thread
asks the map store for the map when its version changed and someone watches the point cloud.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import foxglove
import zenoh
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from resight import foxglove as resight_foxglove
from resight import geometry
from resight.bus import codec, keys
from resight.bus.channels import Closed, RingChannel
from resight.bus.node import Node, RequestError
from resight.v1 import common_pb2, map_pb2

from resight_foxglove_bridge.pipeline import IMAGE_SCHEMAS, MAP_POINTS, POSE_SCHEMAS, BridgePipeline, Outgoing
from resight_foxglove_bridge.settings import FoxgloveSettings

log = logging.getLogger(__name__)


class FoxgloveBridgeService:
    def __init__(self, node: Node, settings: FoxgloveSettings) -> None:
        self.node, self.settings = node, settings
        self.pipeline = BridgePipeline(
            trajectory_points=settings.trajectory_points,
            trajectory_spacing_m=settings.trajectory_spacing_m,
            trajectory_period_ns=int(1e9 / settings.trajectory_hz),
            with_health=settings.with_health,
        )
        self.context = foxglove.Context()
        self.server: Any = None
        self._samples: RingChannel[tuple[zenoh.Sample, int]] = RingChannel(settings.queue)
        self._channels: dict[str, foxglove.Channel] = {}
        self._derived: dict[str, list[foxglove.Channel]] = {}  # a key's companion channels
        self._schemas: dict[type, foxglove.Schema] = {}
        self._lock = threading.Lock()  # _channels: the bridge's and the map's threads
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._prefix = node.settings.key_prefix
        self._map_version: int | None = None
        self.messages = 0
        self.map_clouds = 0
        self._warned: set[str] = set()

    @property
    def port(self) -> int:
        return int(self.server.port) if self.server is not None else 0

    def start(self) -> None:
        s = self.settings
        self.server = foxglove.start_server(
            name="resight",
            host=s.host,
            port=s.port,
            context=self.context,
            message_backlog_size=s.client_backlog,
        )
        if s.host not in ("127.0.0.1", "localhost", "::1"):
            log.warning("Foxglove server on %s:%d: the protocol has no authentication", s.host, self.port)
        log.info("Foxglove WebSocket server on ws://%s:%d (bridging %s)", s.host, self.port, ", ".join(s.key_exprs))
        self._channel(MAP_POINTS, PointCloud)  # advertised before the first map
        for name, target in (("foxglove-bridge", self._run), ("foxglove-map", self._map_loop)):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        for expr in s.key_exprs:
            self.node.subscribe_raw(expr, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self._samples.put((sample, time.time_ns()))

    def _schema(self, cls: type) -> foxglove.Schema:
        schema = self._schemas.get(cls)
        if schema is None:
            schema = self._schemas[cls] = foxglove.Schema(
                name=codec.schema_name(cls), encoding="protobuf", data=resight_foxglove.file_descriptor_set(cls)
            )
        return schema

    def _channel(self, topic: str, cls: type) -> foxglove.Channel:
        with self._lock:
            ch = self._channels.get(topic)
            if ch is None:
                ch = self._channels[topic] = foxglove.Channel(
                    topic, schema=self._schema(cls), message_encoding="protobuf", context=self.context
                )
            return ch

    def _run(self) -> None:
        while True:
            try:
                item = self._samples.get(0.5)
            except Closed:
                return
            if item is None:
                continue
            sample, t_ns = item
            if sample.kind != zenoh.SampleKind.PUT:
                continue
            self.handle(
                keys.without_prefix(self._prefix, str(sample.key_expr)),
                str(sample.encoding),
                sample.payload.to_bytes,
                t_ns,
            )

    def handle(self, key: str, encoding: str, payload: Callable[[], bytes], t_ns: int) -> None:
        """One sample: on its own channel, then its derived messages. The payload is copied out of
        Zenoh's buffer only when a client watches the key or something derived needs it."""
        cls = self.pipeline.raw(key, encoding)
        if cls is None:
            return
        raw = self._channel(key, cls)  # advertised from the first sample on
        known = self._derived.get(key)
        images = known is None or any(ch.has_sinks() for ch in known)
        schema = codec.schema_of(encoding)
        derive = key == keys.MAP_STATS or schema in POSE_SCHEMAS or (schema in IMAGE_SCHEMAS and images)
        if not derive and not raw.has_sinks():
            return
        data = payload()
        self._log(Outgoing(key, cls, data), t_ns)
        if key == keys.MAP_STATS:
            self._note_map(data, encoding)
        outs = self.pipeline.derived(key, encoding, data, t_ns, images=images)
        if key in self.pipeline.malformed and key not in self._warned:
            self._warned.add(key)
            log.warning("%s: a malformed %s payload; nothing derived from it", key, codec.schema_of(encoding))
        if outs and known is None:
            self._derived[key] = [self._channel(o.topic, o.cls) for o in outs]
        for o in outs:
            self._log(o, t_ns)

    def _log(self, out: Outgoing, t_ns: int) -> None:
        self._channel(out.topic, out.cls).log(out.payload, log_time=t_ns)
        self.messages += 1

    def _note_map(self, data: bytes, encoding: str) -> None:
        try:
            stats = codec.decode(data, encoding, map_pb2.MapStats)
        except codec.DecodeError:
            return
        self._map_version = int(stats.map_version)

    def _map_loop(self) -> None:
        sent: int | None = None
        watched = False
        ch = self._channel(MAP_POINTS, PointCloud)
        while not self._stop.wait(self.settings.map_period_s):
            now_watched = ch.has_sinks()
            version = self._map_version
            if now_watched and version is not None and (version != sent or not watched):
                if self.send_map():
                    sent = version
            watched = now_watched

    def send_map(self) -> bool:
        """Ask the map store for the whole map (at most ``map_max_points``) and send it as a cloud."""
        q = map_pb2.MapQuery(
            header=common_pb2.Header(stamp_ns=time.time_ns(), frame_id="world"),
            kind=map_pb2.MapQuery.KIND_REGION,
            min_corner_m=geometry.vec3([-1e3, -1e3, -1e3]),
            max_corner_m=geometry.vec3([1e3, 1e3, 1e3]),
            max_points=self.settings.map_max_points,
        )
        try:
            answer = self.node.request(keys.MAP_QUERY, q, map_pb2.MapAnswer, timeout_s=self.settings.query_timeout_s)
            out = self.pipeline.map_cloud(answer, time.time_ns())
        except (RequestError, ValueError) as exc:
            log.warning("no map for Foxglove: %s", exc)  # asked again at the next period
            return False
        self._log(out, time.time_ns())
        self.map_clouds += 1
        return True

    def health_counters(self) -> dict[str, float]:
        return {
            "foxglove.channels": float(len(self._channels)),
            "foxglove.messages": float(self.messages),
            "foxglove.dropped": float(self._samples.dropped),
            "foxglove.map_clouds": float(self.map_clouds),
        }

    def close(self) -> None:
        self._stop.set()
        self._samples.close()
        for t in self._threads:
            t.join(timeout=3.0)
        if self.server is not None:
            self.server.stop()
            self.server = None
