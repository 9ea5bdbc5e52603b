"""The live Foxglove WebSocket server: bus samples → :class:`BridgePipeline` → Foxglove channels.

Zenoh's callbacks only hand raw samples to a ring (the oldest is dropped when the bridge falls
behind: a live view wants the newest); the bridge's thread strips the test key prefix, advertises a
channel the first time a topic appears (its schema a protobuf FileDescriptorSet) and logs the
message. Image companions are built only while a client subscribes to one of them. The camera
streams and keyframes (:func:`pipeline.on_demand`, megabytes a second, which would also cross a
rover-to-ground link for nobody) are advertised from the start and subscribed on the bus only while a
client subscribes to one of their channels. A second thread asks the map store for the map when its
version changed and someone watches the point cloud.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import foxglove
import zenoh
from foxglove.websocket import ChannelView, Client, ServerListener
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from resight import foxglove as resight_foxglove
from resight import geometry
from resight.bus import codec, keys
from resight.bus.channels import Closed, RingChannel
from resight.bus.node import Node, RequestError
from resight.v1 import common_pb2, map_pb2

from resight_foxglove_bridge.pipeline import (
    IMAGE_SCHEMAS,
    MAP_POINTS,
    POSE_SCHEMAS,
    BridgePipeline,
    Demand,
    Outgoing,
    on_demand,
)
from resight_foxglove_bridge.settings import FoxgloveSettings

log = logging.getLogger(__name__)


class _Listener(ServerListener):
    """foxglove-sdk's server listener: a client's (un)subscription of a channel, to the service."""

    def __init__(self, service: FoxgloveBridgeService) -> None:
        self.service = service

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self.service.watched(int(channel.id), +1)

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        self.service.watched(int(channel.id), -1)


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
        self._channels: dict[tuple[str, str], foxglove.Channel] = {}  # (topic, schema) → channel
        self._demand_of: dict[int, str] = {}  # channel id → the on-demand key it comes from
        self._watchers: dict[str, int] = {}  # on-demand key → subscriptions of its channels
        self._demand_subs: dict[str, Any] = {}  # on-demand key → its bus subscriber while watched
        self._rovers: set[str] = set()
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
        try:
            self.server = foxglove.start_server(
                name="resight",
                host=s.host,
                port=s.port,
                context=self.context,
                message_backlog_size=s.client_backlog,
                server_listener=_Listener(self),
            )
        except RuntimeError as exc:  # the port taken, the host not ours
            raise RuntimeError(
                f"RESIGHT_FOXGLOVE_HOST / RESIGHT_FOXGLOVE_PORT {s.host}:{s.port}: no Foxglove server there: {exc}"
            ) from None
        if s.host not in ("127.0.0.1", "localhost", "::1"):
            log.warning("Foxglove server on %s:%d: the protocol has no authentication", s.host, self.port)
        log.info("Foxglove WebSocket server on ws://%s:%d (bridging %s)", s.host, self.port, ", ".join(s.key_exprs))
        self._channel(MAP_POINTS, PointCloud)  # advertised before the first map
        self._advertise(on_demand(None))
        for rover in s.rovers:
            self._see_rover(rover)
        for name, target in (("foxglove-bridge", self._run), ("foxglove-map", self._map_loop)):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        for expr in s.key_exprs + ([keys.HEALTH_ALL] if s.with_health else []):
            self.node.subscribe_raw(expr, self._on_sample)

    def _see_rover(self, rover_id: str) -> None:
        if rover_id not in self._rovers:
            self._rovers.add(rover_id)
            self._advertise(on_demand(rover_id))

    def _advertise(self, demands: list[Demand]) -> None:
        for d in demands:
            chans = [self._channel(d.key, d.cls)] + [self._channel(t, c) for t, c in d.companions]
            with self._lock:
                for ch in chans:
                    self._demand_of[ch.id()] = d.key
            if d.companions:
                self._derived[d.key] = chans[1:]

    def watched(self, channel_id: int, delta: int) -> None:
        """A client (un)subscribed a channel: an on-demand key is on the bus while any of its channels is
        watched (called on foxglove-sdk's thread)."""
        with self._lock:
            key = self._demand_of.get(channel_id)
            if key is None:
                return
            n = self._watchers[key] = max(0, self._watchers.get(key, 0) + delta)
            sub = self._demand_subs.pop(key, None) if n == 0 else None
            start = n > 0 and key not in self._demand_subs
            if start:
                self._demand_subs[key] = None  # reserved: declared below, outside the lock
        if sub is not None:
            sub.undeclare()
            log.info("Foxglove: nobody watches %s: unsubscribed", key)
        if start:
            # declared here, not through the node (which keeps what it declares until it closes)
            new: Any = self.node.session.declare_subscriber(self.node.key(key), self._on_sample)
            with self._lock:
                kept = self._watchers.get(key, 0) > 0 and self._demand_subs.get(key) is None
                if kept:
                    self._demand_subs[key] = new
            if kept:
                log.info("Foxglove: a client watches %s: subscribed", key)
            else:  # unwatched again meanwhile
                new.undeclare()

    def demand_subscribed(self, key: str) -> bool:
        with self._lock:
            return self._demand_subs.get(key) is not None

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
            name = codec.schema_name(cls)
            ch = self._channels.get((topic, name))
            if ch is None:
                ch = self._channels[(topic, name)] = foxglove.Channel(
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
        if key.startswith(f"{keys.ROOT}/rover/"):
            try:
                self._see_rover(keys.parse_vehicle(key)[1])  # its cameras: advertised, on demand
            except keys.KeyError_:
                pass
        raw = self._channel(key, cls)  # advertised from the first sample on
        known = self._derived.get(key)
        images = known is None or any(ch.has_sinks() for ch in known)
        schema = codec.schema_of(encoding)
        derive = (
            key in (keys.MAP_STATS, keys.MISSION_STATUS)  # the map's version; the mission's transitions, logged
            or schema in POSE_SCHEMAS
            or (schema in IMAGE_SCHEMAS and images)
        )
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
        elif known is not None:  # a companion of a schema no channel has yet (a new encoding): watched too
            for o in outs:
                ch = self._channel(o.topic, o.cls)
                if ch not in known:
                    known.append(ch)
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
        with self._lock:
            subs = [s for s in self._demand_subs.values() if s is not None]
            self._demand_subs.clear()
        for sub in subs:
            sub.undeclare()
        self._samples.close()
        for t in self._threads:
            t.join(timeout=3.0)
        if self.server is not None:
            self.server.stop()
            self.server = None
