"""The dashboard's side of the bus: subscriptions, the latest state, the render and map loops.

Every handler runs on a Node worker thread (never on Zenoh's own threads, except the liveliness
callback, which only updates a dict, and the camera gate, which only drops samples). Handlers turn
messages into page items (JSON text or a binary image / map frame) and ``Hub.post`` them. Nothing
here blocks the event loop.

A viewer costs only what it shows: the camera streams (rover RGB-D, drone video: megabytes a
second) are subscribed only while someone watches (a browser connected, or an HTTP client that
asked for an image within ``image_lease_s``), and then admitted at most ``image_max_hz`` per stream
on arrival, before they are decoded; the renderer's view and the map are fetched only while
someone watches too. Unwatched, only the small telemetry streams arrive.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh
from google.protobuf.message import Message
from resight import geometry, readiness, vehicles, video
from resight.bus import keys
from resight.bus.channels import FifoChannel, RingChannel, _Channel
from resight.bus.node import Node, RequestError
from resight.v1 import (
    common_pb2,
    drone_pb2,
    health_pb2,
    map_pb2,
    mission_pb2,
    render_pb2,
    rover_pb2,
    sim_pb2,
    tracker_pb2,
)

from resight_dashboard import imaging
from resight_dashboard.bridge.state import GatedRing, RateGate, ServiceRow, StreamSeen, Trajectory
from resight_dashboard.bridge.wire import finite, frame_bytes, json_item, to_dict
from resight_dashboard.hub import Hub, Item
from resight_dashboard.settings import DashboardSettings

log = logging.getLogger(__name__)

MAX_SERVICES = 128

# a drone state older than this is no fresh state (drone_link sends them at 10 Hz or more), s
STATE_FRESH_S = 2.0


class Bridge:
    """Subscribes to every stream the page shows and keeps the latest of each."""

    def __init__(self, node: Node, settings: DashboardSettings, hub: Hub) -> None:
        self.node, self.settings, self.hub = node, settings, hub
        self.prefix = node.settings.key_prefix
        self._lock = threading.Lock()
        self._ids: dict[str, set[str]] = {"drone": set(settings.drones), "rover": set(settings.rovers)}
        self._warned_cap: set[str] = set()
        self._streams: dict[str, StreamSeen] = {}
        self._images: dict[str, tuple[dict[str, Any], bytes]] = {}
        # Per topic the page's JSON, or (while no browser is connected) how to build it when asked.
        self._telemetry: dict[str, dict[str, Any] | Callable[[], dict[str, Any]]] = {}
        self._unposted: set[str] = set()  # topics that changed while no browser was connected
        self._traj: dict[str, Trajectory] = {}
        self._traj_dirty = False
        self._services: dict[tuple[str, str], ServiceRow] = {}
        self._intrinsics: dict[str, common_pb2.CameraIntrinsics] = {}
        # drone video: H.264 units must all be decoded, in order (one decoder per drone; the video
        # worker thread alone uses these), and a picture is made at most image_max_hz
        self._h264: dict[str, video.H264Decoder] = {}
        self._video_gate = RateGate(settings.image_max_hz)
        self._tracked: dict[str, tracker_pb2.TrackedPose] = {}
        self._map_version: int | None = None
        # what a mission waits for (resight.readiness): map points, each drone's last state (when, stale,
        # flying), the rovers with a pose
        self._map_points: int | None = None
        self._drone_states: dict[str, tuple[float, bool, bool]] = {}
        self._rover_posed: set[str] = set()
        self._map_fetched_version: int | None = None
        self._map_bounds: tuple[list[float], list[float]] | None = None
        self._stop = threading.Event()
        # Camera subscriptions, declared only while watched (see the module docstring).
        self._cameras: dict[str, _Channel[zenoh.Sample]] = {}
        self._lease_until = 0.0
        self._wake = threading.Event()  # the tick thread: clients or the lease changed
        self._watched = threading.Event()  # the render and map loops run while set
        self._image_posted = threading.Condition(self._lock)
        self._image_t: dict[str, float] = {}
        self._threads: list[threading.Thread] = []
        self._liveliness_sub: Any = None
        self._meta_version = 0

    # -- vehicles -----------------------------------------------------------------------------
    def known(self, kind: str, vehicle_id: str) -> bool:
        with self._lock:
            return vehicle_id in self._ids.get(kind, set())

    def vehicles(self) -> dict[str, list[str]]:
        with self._lock:
            return {"drones": sorted(self._ids["drone"]), "rovers": sorted(self._ids["rover"])}

    def _register(self, kind: str, vehicle_id: str) -> bool:
        """True when the vehicle is (now) known; False when the cap refuses it."""
        warn = added = False
        with self._lock:
            ids = self._ids[kind]
            if vehicle_id in ids:
                return True
            if len(ids) >= self.settings.max_vehicles:
                name = f"{kind}/{vehicle_id}"
                warn = name not in self._warned_cap and len(self._warned_cap) < 64
                self._warned_cap.add(name) if warn else None
            else:
                ids.add(vehicle_id)
                self._meta_version += 1
                added = True
        if warn:
            log.warning(
                "ignoring %s %s: already tracking %d (RESIGHT_DASHBOARD_MAX_VEHICLES)",
                kind,
                vehicle_id,
                self.settings.max_vehicles,
            )
        if added:
            log.info("dashboard: new %s %s seen on the bus", kind, vehicle_id)
            self.hub.post(json_item("meta", self.meta()))
        return added

    def bus_key(self, key: str) -> str:
        return self.node.key(key)

    def meta(self) -> dict[str, Any]:
        """What the page needs to lay itself out: vehicles and the bus key behind every panel."""
        v = self.vehicles()
        panels: dict[str, str] = {
            "map": self.bus_key(keys.MAP_QUERY),
            "map/stats": self.bus_key(keys.MAP_STATS),
            "mission/status": self.bus_key(keys.MISSION_STATUS),
            "services": self.bus_key(keys.ALIVE_ALL),
        }
        for r in v["rovers"]:
            panels[f"rover/{r}/color"] = self.bus_key(keys.rover_preview(r))
            panels[f"rover/{r}/depth"] = self.bus_key(keys.rover_preview(r))
            panels[f"rover/{r}/pose"] = self.bus_key(keys.rover_pose(r))
            panels[f"rover/{r}/odom"] = self.bus_key(keys.rover_odom(r))
            panels[f"rover/{r}/detection"] = self.bus_key(keys.rover_detection(r))
        for d in v["drones"]:
            panels[f"drone/{d}/video"] = self.bus_key(keys.drone_video(d))
            panels[f"drone/{d}/render"] = self.bus_key(keys.RENDER_VIEW)
            panels[f"drone/{d}/state"] = self.bus_key(keys.drone_state(d))
            panels[f"drone/{d}/pose"] = self.bus_key(keys.drone_pose(d))
            panels[f"drone/{d}/link"] = self.bus_key(keys.drone_link(d))
        return {**v, "panels": panels, "deck_size_m": vehicles.DECK_SIZE_M, "depth_max_m": self.settings.depth_max_m}

    # -- lifecycle ----------------------------------------------------------------------------
    def start(self) -> None:
        n = self.node
        telemetry: list[tuple[str, type[Message], Callable[[Any, str], None]]] = [
            (keys.vehicle_any("drone", "state"), drone_pb2.DroneState, self._on_drone_state),
            (keys.vehicle_any("drone", "pose"), tracker_pb2.TrackedPose, self._on_tracked),
            (keys.vehicle_any("drone", "link"), drone_pb2.DroneLinkStatus, self._on_vehicle_json),
            (keys.vehicle_any("rover", "pose"), rover_pb2.RoverPose, self._on_rover_pose),
            (keys.vehicle_any("rover", "odom"), rover_pb2.WheelOdometry, self._on_odom),
            (keys.vehicle_any("rover", "detection"), tracker_pb2.DroneDetection, self._on_vehicle_json),
            (keys.SIM_TRUTH_ALL, sim_pb2.TruthPose, self._on_truth),
            (keys.MAP_STATS, map_pb2.MapStats, self._on_map_stats),
            (keys.MISSION_STATUS, mission_pb2.MissionStatus, self._on_mission),
            (keys.HEALTH_ALL, health_pb2.ServiceHealth, self._on_health),
        ]
        for key, msg_type, handler in telemetry:
            n.subscribe(key, msg_type, handler, channel=RingChannel(32))
        self._liveliness_sub = n.session.liveliness().declare_subscriber(
            n.key(keys.ALIVE_ALL), self._on_alive, history=True
        )
        self.hub.post(json_item("meta", self.meta()))
        self.hub.on_clients(lambda _n: self._wake.set())
        for name, target in (
            ("dash-tick", self._tick_loop),
            ("dash-render", self._render_loop),
            ("dash-map", self._map_loop),
        ):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        self._watched.set()  # the loops wait for it; they see _stop next
        for t in self._threads:
            t.join(timeout=3.0)
        try:
            self._watch_cameras(False)
        except zenoh.ZError as exc:  # the session is already closed
            log.debug("camera undeclare failed: %s", exc)
        if self._liveliness_sub is not None:
            try:
                self._liveliness_sub.undeclare()
            except zenoh.ZError as exc:
                log.debug("liveliness undeclare failed: %s", exc)
            self._liveliness_sub = None

    # -- bookkeeping --------------------------------------------------------------------------
    def _seen(self, panel: str, key: str) -> None:
        now = time.monotonic()
        with self._lock:
            s = self._streams.get(panel)
            if s is None:
                if len(self._streams) >= 4 * MAX_SERVICES:
                    return
                s = self._streams[panel] = StreamSeen(key)
            s.count += 1
            s.last_t = now

    def streams(self) -> list[dict[str, Any]]:
        now = time.monotonic()
        with self._lock:
            return [
                {"panel": p, "key": s.key, "count": s.count, "age_s": round(now - s.last_t, 3)}
                for p, s in sorted(self._streams.items())
            ]

    def _vehicle(self, key: str) -> tuple[str, str, str] | None:
        try:
            kind, vid, topic = keys.parse_vehicle(key, self.prefix)
        except keys.KeyError_ as exc:
            self.node.warn_once(key, f"unexpected key: {exc}")
            return None
        if not self._register(kind, vid):
            return None
        return kind, vid, topic

    def _post_json(self, topic: str, data: dict[str, Any] | Callable[[], dict[str, Any]], key: str) -> None:
        """Keep and post a panel's JSON. With no browser connected it is only kept (as its builder:
        nothing is converted or encoded for nobody), and posted when one connects."""
        self._seen(topic, key)
        if self.hub.n_clients == 0:
            with self._lock:
                self._telemetry[topic] = data
                self._unposted.add(topic)
            return
        d = data() if callable(data) else data
        with self._lock:
            self._telemetry[topic] = d
            self._unposted.discard(topic)
        self.hub.post(json_item(topic, d))

    def telemetry(self) -> dict[str, dict[str, Any]]:
        with self._lock:
            kept = dict(self._telemetry)
        out = {t: (v() if callable(v) else v) for t, v in kept.items()}
        with self._lock:  # built once: keep the dicts unless a newer message came meanwhile
            for t, v in kept.items():
                if callable(v) and self._telemetry.get(t) is v:
                    self._telemetry[t] = out[t]
        return out

    def _post_unposted(self) -> None:
        """Post the panels that changed while no browser was connected (on a connect)."""
        with self._lock:
            topics, self._unposted = self._unposted, set()
        if topics:
            built = self.telemetry()
            for t in sorted(topics):
                if t not in built:
                    continue
                try:
                    self.hub.post(json_item(t, built[t]))
                except ValueError as exc:  # a non-finite number the JSON refuses: this panel only
                    self.node.warn_once(t, f"unpostable panel: {exc}")

    def latest_image(self, stream: str) -> tuple[dict[str, Any], bytes] | None:
        with self._lock:
            return self._images.get(stream)

    def fresh_image(self, stream: str, timeout_s: float) -> tuple[dict[str, Any], bytes] | None:
        """The newest image of ``stream`` for an HTTP client (blocking: call it off the event loop).

        Asking counts as watching for ``image_lease_s``. When nobody was watching, the cameras were
        not subscribed and the stored image may be old: wait up to ``timeout_s`` for the next one.
        """
        now = time.monotonic()
        with self._lock:
            was_watched = self._watched.is_set()
            self._lease_until = max(self._lease_until, now + self.settings.image_lease_s)
        self._wake.set()
        with self._image_posted:
            if not was_watched:
                self._image_posted.wait_for(lambda: self._image_t.get(stream, -1.0) >= now, timeout_s)
            return self._images.get(stream)

    def cameras_subscribed(self) -> bool:
        with self._lock:
            return bool(self._cameras)

    def _is_watched(self, now: float) -> bool:
        with self._lock:
            return self.hub.n_clients > 0 or now < self._lease_until

    def _camera_streams(
        self,
    ) -> list[tuple[str, type[Message], Callable[[Any, str], None], Callable[[], _Channel[zenoh.Sample]]]]:
        hz = self.settings.image_max_hz
        return [
            # the rover camera's preview (rover_sensing makes it, compressed, only while someone
            # subscribes; never the 1.5 MB raw frames); what would not be shown is never decoded
            (keys.vehicle_any("rover", "preview"), rover_pb2.RgbdFrame, self._on_rgbd, lambda: GatedRing(2, hz)),
            # H.264 units: every one (~1.5 ms each to decode), pictures made at image_max_hz
            (keys.vehicle_any("drone", "video"), drone_pb2.DroneVideoFrame, self._on_video, lambda: FifoChannel(120)),
        ]

    def _watch_cameras(self, on: bool) -> None:
        """Declare (on) or undeclare (off) the camera subscriptions; the tick thread and close only."""
        with self._lock:
            before = len(self._cameras)
        if on:
            for key, msg_type, handler, channel in self._camera_streams():
                if key not in self._cameras:
                    ch = self.node.subscribe(key, msg_type, handler, channel=channel())
                    with self._lock:
                        self._cameras[key] = ch
            if not before:
                log.info("dashboard: watched: subscribed to the camera streams")
            return
        while True:
            with self._lock:
                if not self._cameras:
                    break
                _, ch = self._cameras.popitem()
            self.node.unsubscribe(ch)
        if before:
            log.info("dashboard: nobody watches: unsubscribed from the camera streams")

    def _post_image(self, stream: str, img: np.ndarray[Any, Any], order: str, header: dict[str, Any]) -> None:
        """Downscale, then reorder the channels, then encode; ``order`` is "rgb" or "bgr"."""
        jpeg, w, h = imaging.jpeg_scaled(
            img, "bgr" if order == "bgr" else "rgb", self.settings.image_max_side_px, self.settings.jpeg_quality
        )
        self._post_jpeg(stream, jpeg, {**header, "width": w, "height": h})

    def _post_jpeg(self, stream: str, jpeg: bytes, header: dict[str, Any]) -> None:
        head = {"type": "image", "stream": stream, "mime": "image/jpeg", **header}
        with self._image_posted:
            self._images[stream] = (head, jpeg)
            self._image_t[stream] = time.monotonic()
            self._image_posted.notify_all()
        self.hub.post(Item(stream, data=frame_bytes(head, jpeg)))

    def _trajectory(self, name: str, x: float, y: float) -> None:
        with self._lock:
            t = self._traj.get(name)
            if t is None:
                t = self._traj[name] = Trajectory(self.settings.trajectory_points, self.settings.trajectory_spacing_m)
            if t.add(x, y):
                self._traj_dirty = True

    def trajectories(self) -> dict[str, list[tuple[float, float]]]:
        with self._lock:
            return {k: list(t.points) for k, t in self._traj.items()}

    # -- handlers (Node worker threads) ---------------------------------------------------------
    def _on_rgbd(self, msg: rover_pb2.RgbdFrame, key: str) -> None:
        v = self._vehicle(key)
        if v is None:
            return
        _, rid, topic = v
        self._seen(f"rover/{rid}/{topic}", key)
        base = {"seq": msg.seq, "stamp_ns": msg.header.stamp_ns, "key": key}
        try:
            if msg.color.data:
                color = msg.color
                if color.encoding in ("jpeg", "png"):
                    img = imaging.decode_jpeg_rgb(
                        color.data, color.width, color.height, self.settings.image_max_side_px
                    )
                    order = "rgb"
                else:
                    img = np.asarray(geometry.image_array(color))  # a view of the message's bytes
                    order = "bgr" if color.encoding == "bgr8" else "rgb"
                self._post_image(f"rover/{rid}/color", img, order, base)
                self._seen(f"rover/{rid}/color", key)
            if msg.depth.data:
                self._post_depth(f"rover/{rid}/depth", msg, base)
                self._seen(f"rover/{rid}/depth", key)
        except ValueError as exc:
            self.node.warn_once(key, f"bad image: {exc}")

    def _post_depth(self, stream: str, msg: rover_pb2.RgbdFrame, base: dict[str, Any]) -> None:
        """The colourised depth: scaled (nearest) first, then coloured; 16UC1 by one table look-up."""
        if msg.depth.encoding == "png":  # the rover's preview: 16-bit grey PNG (Pillow's, not OpenCV's)
            depth = imaging.decode_png(msg.depth.data)
        else:
            depth = np.asarray(geometry.image_array(msg.depth))
        max_side, max_m = self.settings.image_max_side_px, self.settings.depth_max_m
        if msg.depth.encoding == "16UC1" or (msg.depth.encoding == "png" and depth.dtype == np.uint16):
            small = imaging.downscale_nearest(depth, max_side)
            rgb = imaging.colorize_depth_u16_rgb(small, msg.depth_scale, max_m)
            ratio, median = imaging.depth_stats_u16(small, msg.depth_scale)
        else:
            depth_m = imaging.downscale_depth(imaging.depth_to_m(depth, msg.depth.encoding, msg.depth_scale), max_side)
            rgb = imaging.colorize_depth(depth_m, max_m)
            valid = depth_m[np.isfinite(depth_m) & (depth_m > 0)]
            ratio = float(valid.size) / max(1, depth_m.size)
            median = float(np.median(valid)) if valid.size else None
        extra = {"valid_ratio": round(ratio, 4), "median_m": finite(median) if median is not None else None}
        self._post_image(stream, rgb, "rgb", {**base, **extra})

    def _on_video(self, msg: drone_pb2.DroneVideoFrame, key: str) -> None:
        v = self._vehicle(key)
        if v is None:
            return
        _, did, _ = v
        if msg.intrinsics.width > 0:
            with self._lock:
                self._intrinsics[did] = msg.intrinsics
        stream = f"drone/{did}/video"
        self._seen(stream, key)
        if not msg.image.data:
            return
        base = {"seq": msg.seq, "stamp_ns": msg.header.stamp_ns, "key": key}
        image, max_side = msg.image, self.settings.image_max_side_px
        try:
            if image.encoding == "h264":
                dec = self._h264.get(did)
                if dec is None:
                    dec = self._h264[did] = video.H264Decoder()
                pic = dec.decode(image.data, int(msg.seq), msg.keyframe)  # every unit, shown or not
                if pic is None or not self._video_gate.ready(stream, time.monotonic()):
                    return
                w, h = imaging.fit_size(pic.width, pic.height, max_side)
                rgb = pic.frame.reformat(width=w, height=h, format="rgb24").to_ndarray()  # one swscale pass
                self._post_image(stream, np.ascontiguousarray(rgb), "rgb", base)
                return
            if not self._video_gate.ready(stream, time.monotonic()):
                return
            if image.encoding == "jpeg" and 0 < max(image.width, image.height) <= max_side:
                self._post_jpeg(stream, bytes(image.data), {**base, "width": image.width, "height": image.height})
                return
            if image.encoding in ("jpeg", "png"):
                self._post_image(
                    stream, imaging.decode_jpeg_rgb(image.data, image.width, image.height, max_side), "rgb", base
                )
                return
            img = np.asarray(geometry.image_array(image))  # a view of the message's bytes
            self._post_image(stream, img, "bgr" if image.encoding == "bgr8" else "rgb", base)
        except ValueError as exc:
            self.node.warn_once(key, f"bad image: {exc}")

    def _on_vehicle_json(self, msg: Message, key: str) -> None:
        v = self._vehicle(key)
        if v is None:
            return
        kind, vid, topic = v
        self._post_json(f"{kind}/{vid}/{topic}", lambda: to_dict(msg), key)

    def _on_drone_state(self, msg: drone_pb2.DroneState, key: str) -> None:
        v = self._vehicle(key)
        if v is not None:
            with self._lock:
                self._drone_states[v[1]] = (time.monotonic(), msg.stale, msg.flying)
        self._on_vehicle_json(msg, key)

    def _on_tracked(self, msg: tracker_pb2.TrackedPose, key: str) -> None:
        v = self._vehicle(key)
        if v is None:
            return
        _, did, _ = v

        def build() -> dict[str, Any]:
            d = to_dict(msg)
            cov = list(msg.covariance)
            if len(cov) == 9:
                try:
                    a, b, ang = imaging.ellipse_2d([[cov[0], cov[1]], [cov[3], cov[4]]])
                    d["ellipse_95"] = {"a_m": finite(a, 5), "b_m": finite(b, 5), "angle_rad": finite(ang, 5)}
                except ValueError as exc:
                    self.node.warn_once(key, f"bad covariance: {exc}")
            return d

        with self._lock:
            self._tracked[did] = msg
        p = msg.position_m
        self._trajectory(f"drone/{did}/estimate", p.x, p.y)
        self._post_json(f"drone/{did}/pose", build, key)

    def _on_rover_pose(self, msg: rover_pb2.RoverPose, key: str) -> None:
        v = self._vehicle(key)
        if v is not None:
            with self._lock:
                self._rover_posed.add(v[1])
        self._rover_base_pose(msg, msg.T_world_base, key, "pose", "estimate")

    def _on_odom(self, msg: rover_pb2.WheelOdometry, key: str) -> None:
        self._rover_base_pose(msg, msg.T_world_base, key, "odom", "odom")

    def _rover_base_pose(self, msg: Message, pose: common_pb2.Pose, key: str, stream: str, track: str) -> None:
        """A rover base pose (the estimate or the wheel odometry): panel JSON plus its trajectory."""
        v = self._vehicle(key)
        if v is None:
            return
        _, rid, _ = v
        xy_yaw: tuple[float | None, ...] | None = None
        try:
            T = geometry.pose_to_T(pose)
            xy_yaw = finite(T[0, 3]), finite(T[1, 3]), finite(geometry.yaw_of(T))
            self._trajectory(f"rover/{rid}/{track}", float(T[0, 3]), float(T[1, 3]))
        except ValueError as exc:
            self.node.warn_once(key, f"bad pose: {exc}")

        def build() -> dict[str, Any]:
            d = to_dict(msg)
            if xy_yaw is not None:
                d["x_m"], d["y_m"], d["yaw_rad"] = xy_yaw
            return d

        self._post_json(f"rover/{rid}/{stream}", build, key)

    def _on_truth(self, msg: sim_pb2.TruthPose, key: str) -> None:
        try:
            kind, vid = keys.parse_truth(key, self.prefix)
            T = geometry.pose_to_T(msg.T_world_body)
        except ValueError as exc:
            self.node.warn_once(key, f"bad truth: {exc}")
            return
        if not self._register(kind, vid):
            return
        d = {
            "vehicle_id": vid,
            "kind": kind,
            "x_m": finite(T[0, 3]),
            "y_m": finite(T[1, 3]),
            "z_m": finite(T[2, 3]),
            "yaw_rad": finite(geometry.yaw_of(T)),
            "flying": msg.flying,
            "stamp_ns": msg.header.stamp_ns,
        }
        self._trajectory(f"{kind}/{vid}/truth", float(T[0, 3]), float(T[1, 3]))
        self._post_json(f"truth/{kind}/{vid}", d, key)

    def _on_map_stats(self, msg: map_pb2.MapStats, key: str) -> None:
        with self._lock:
            self._map_version = int(msg.map_version)
            self._map_points = int(msg.points)
            if msg.HasField("min_corner_m") and msg.HasField("max_corner_m"):
                lo, hi = msg.min_corner_m, msg.max_corner_m
                self._map_bounds = ([lo.x, lo.y, lo.z], [hi.x, hi.y, hi.z])
        self._post_json("map/stats", lambda: to_dict(msg), key)

    def _on_mission(self, msg: mission_pb2.MissionStatus, key: str) -> None:
        self._post_json("mission/status", lambda: to_dict(msg), key)

    def _on_health(self, msg: health_pb2.ServiceHealth, key: str) -> None:
        name = (msg.service, msg.instance)
        with self._lock:
            row = self._services.get(name)
            if row is None:
                if len(self._services) >= MAX_SERVICES:
                    return
                row = self._services[name] = ServiceRow(msg.service, msg.instance)
            row.health, row.health_t = msg, time.monotonic()

    def _on_alive(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if self.prefix:
            head = self.prefix.rstrip("/") + "/"
            key = key[len(head) :] if key.startswith(head) else key
        try:
            service, instance = keys.parse_alive(key)
        except keys.KeyError_ as exc:
            self.node.warn_once(key, f"unexpected liveliness key: {exc}")
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            row = self._services.get((service, instance))
            if row is None:
                if len(self._services) >= MAX_SERVICES:
                    return
                row = self._services[(service, instance)] = ServiceRow(service, instance)
            if row.alive != alive:
                row.alive, row.alive_changed_t = alive, time.monotonic()

    def readiness(self, rover_id: str = "0") -> dict[str, Any]:
        """Per drone: whether its mission could start now and what it still waits for
        (:mod:`resight.readiness`, from what the dashboard heard: the same as ``resight status``)."""
        now = time.monotonic()
        drones = self.vehicles()["drones"]
        with self._lock:
            heard = readiness.Heard(
                alive={r.service for r in self._services.values() if r.alive},
                map_points=self._map_points,
                rover_pose=set(self._rover_posed),
            )
            for d, (t, stale, flying) in self._drone_states.items():
                if not stale and now - t < STATE_FRESH_S:
                    heard.fresh_state.add(d)
                if flying:
                    heard.flying.add(d)
            for r in self._services.values():
                if r.service == "drone_link" and r.health is not None:
                    rates = [(x.key, x.outgoing, x.count) for x in r.health.rates]
                    for d in drones:
                        n = readiness.video_frames(rates, keys.drone_video(d))
                        heard.video_frames[d] = max(heard.video_frames.get(d, 0), n)
        out = {}
        for d in drones:
            waiting = readiness.waiting_for(heard, d, rover_id)
            out[d] = {"ready": not waiting, "waiting_for": waiting, "summary": readiness.summary(waiting)}
        return {"drones": out}

    def services(self) -> list[dict[str, Any]]:
        now = time.monotonic()
        out = []
        with self._lock:
            rows = sorted(self._services.values(), key=lambda r: (r.service, r.instance))
            for r in rows:
                h = r.health
                item: dict[str, Any] = {
                    "service": r.service,
                    "instance": r.instance,
                    "alive": r.alive,
                    "since_s": round(now - r.alive_changed_t, 1),
                }
                if h is not None:
                    item.update(
                        {
                            "status": h.status,
                            "health_age_s": round(now - r.health_t, 2),
                            "pid": h.pid,
                            "host": h.host,
                            "uptime_s": finite(h.uptime_s, 1),
                            "cpu_pct": finite(h.cpu_pct, 1),
                            "rss_mb": finite(h.rss_mb, 1),
                            "rates": [
                                {
                                    "key": t.key,
                                    "outgoing": t.outgoing,
                                    "rate_hz": finite(t.rate_hz, 2),
                                    "count": t.count,
                                    "dropped": t.dropped,
                                    "rejected": t.rejected,
                                }
                                for t in h.rates
                            ],
                        }
                    )
                out.append(item)
        return out

    # -- loops --------------------------------------------------------------------------------
    def _tick_loop(self) -> None:
        """Follow who watches (subscribe / unsubscribe the cameras) and, while a browser is connected,
        post the services table, trajectories and meta once a second (and at once on a connect).
        Unwatched it sleeps until a client connects or an HTTP client asks for an image."""
        last_meta = -1
        while not self._stop.is_set():
            self._wake.clear()
            now = time.monotonic()
            watched, retry = self._is_watched(now), False
            try:
                self._watch_cameras(watched)
            except zenoh.ZError as exc:
                log.warning("dashboard: changing the camera subscriptions failed (%s); trying again in 1 s", exc)
                retry = True
            if watched:
                self._watched.set()
            else:
                self._watched.clear()
            if self.hub.n_clients > 0:
                try:
                    last_meta = self._tick(last_meta)
                except Exception:
                    log.exception("dashboard tick failed; continuing")
            with self._lock:
                lease_left = self._lease_until - now
            if self.hub.n_clients > 0 or retry:
                self._wake.wait(1.0)
            elif lease_left > 0:
                self._wake.wait(lease_left + 0.05)
            else:
                self._wake.wait()  # until a client connects or an HTTP client asks for an image

    def _tick(self, last_meta: int) -> int:
        self._post_unposted()
        self.hub.post(json_item("services", {"services": self.services()}))
        self.hub.post(json_item("ready", self.readiness()))
        self.hub.post(json_item("streams", {"streams": self.streams()}))
        with self._lock:
            dirty, self._traj_dirty = self._traj_dirty, False
            mv = self._meta_version
        if dirty:
            self.hub.post(json_item("trajectories", {"trajectories": self.trajectories()}))
        if mv != last_meta:
            self.hub.post(json_item("meta", self.meta()))
        return mv

    def _wait_watched(self) -> bool:
        """Block while nobody watches; False once the bridge stops."""
        self._watched.wait()
        return not self._stop.is_set()

    def _render_loop(self) -> None:
        if self.settings.render_hz <= 0:
            return
        period = 1.0 / self.settings.render_hz
        while self._wait_watched():
            with self._lock:
                jobs = [(d, self._tracked[d], self._intrinsics.get(d)) for d in sorted(self._tracked)]
            for did, pose, intr in jobs:
                try:
                    self._render_one(did, pose, intr)
                except Exception:
                    log.exception("render view for drone %s failed; continuing", did)
            self._stop.wait(period)

    def render_request(
        self, pose: tracker_pb2.TrackedPose, intr: common_pb2.CameraIntrinsics
    ) -> render_pb2.RenderRequest:
        """The renderer request for the view from a drone's tracked pose with its camera's intrinsics."""
        try:
            T_body = geometry.pose_to_T(pose.T_world_body)
        except ValueError:
            p = pose.position_m
            T_body = geometry.body_pose(p.x, p.y, p.z, pose.yaw_rad)
        T_cam = geometry.camera_from_body(T_body)
        w, h, fx, fy, cx, cy = imaging.scaled_intrinsics(
            intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy, self.settings.render_width_px
        )
        return render_pb2.RenderRequest(
            header=common_pb2.Header(stamp_ns=time.time_ns(), frame_id="world"),
            T_world_camera=[geometry.T_to_pose(T_cam)],
            intrinsics=geometry.intrinsics(w, h, fx, fy, cx, cy),
            want_color=True,
            want_depth=False,
        )

    def _render_one(self, did: str, pose: tracker_pb2.TrackedPose, intr: common_pb2.CameraIntrinsics | None) -> None:
        topic = f"drone/{did}/render_status"
        key = self.bus_key(keys.RENDER_VIEW)
        if intr is None:
            self._post_json(
                topic,
                {"ok": False, "error": f"waiting for intrinsics on {self.bus_key(keys.drone_video(did))}"},
                key,
            )
            return
        req = self.render_request(pose, intr)
        try:
            resp = self.node.request(
                keys.RENDER_VIEW, req, render_pb2.RenderResponse, timeout_s=self.settings.query_timeout_s
            )
        except RequestError as exc:
            self._post_json(topic, {"ok": False, "error": str(exc)}, key)
            return
        if resp.error or not resp.views or not resp.views[0].color.data:
            self._post_json(topic, {"ok": False, "error": resp.error or "renderer returned no colour view"}, key)
            return
        view = resp.views[0]
        img = np.asarray(geometry.image_array(view.color))
        self._post_image(
            f"drone/{did}/render",
            img,
            "bgr" if view.color.encoding == "bgr8" else "rgb",
            {
                "stamp_ns": pose.header.stamp_ns,
                "key": key,
                "render_ms": finite(resp.render_ms, 2),
                "map_version": resp.map_version,
                "valid_ratio": finite(view.valid_ratio, 3),
            },
        )
        self._post_json(
            topic, {"ok": True, "render_ms": finite(resp.render_ms, 2), "map_version": resp.map_version}, key
        )

    def _map_loop(self) -> None:
        period = self.settings.map_period_s
        while self._wait_watched():
            with self._lock:
                version, fetched = self._map_version, self._map_fetched_version
            # Fetch when the map changed (at most once a period), or every 5 periods when no stats arrive.
            if fetched is None or version != fetched:
                try:
                    self.fetch_map()
                except Exception:
                    log.exception("map fetch failed; continuing")
            self._stop.wait(period if version is not None else 5 * period)

    def fetch_map(self) -> int:
        """Ask the map store for the points of the whole map; post the top-down view; its size."""
        with self._lock:
            bounds, version = self._map_bounds, self._map_version
        lo, hi = bounds if bounds is not None else ([-1e3, -1e3, -1e3], [1e3, 1e3, 1e3])
        q = map_pb2.MapQuery(
            kind=map_pb2.MapQuery.KIND_REGION,
            min_corner_m=geometry.vec3(lo),
            max_corner_m=geometry.vec3(hi),
            max_points=self.settings.map_max_points,
            header=common_pb2.Header(stamp_ns=time.time_ns(), frame_id="world"),
        )
        key = self.bus_key(keys.MAP_QUERY)
        try:
            ans = self.node.request(keys.MAP_QUERY, q, map_pb2.MapAnswer, timeout_s=self.settings.query_timeout_s)
        except RequestError as exc:
            self._post_json("map/status", {"ok": False, "error": str(exc)}, key)
            return 0
        if ans.error:
            self._post_json("map/status", {"ok": False, "error": ans.error}, key)
            return 0
        pts = np.frombuffer(ans.points_xyz_f32, dtype="<f4")
        if pts.size % 3:
            self._post_json(
                "map/status",
                {"ok": False, "error": f"points_xyz_f32 has {pts.size} floats, not a multiple of 3"},
                key,
            )
            return 0
        pts = pts.reshape(-1, 3)
        cols_raw = np.frombuffer(ans.colors_rgb8, dtype=np.uint8)
        cols = cols_raw.reshape(-1, 3) if cols_raw.size == pts.size else None
        xy, rgb = imaging.top_down(pts, cols, self.settings.map_cell_m)
        mv = int(ans.stats.map_version) if ans.HasField("stats") else (version or 0)
        with self._lock:
            self._map_fetched_version = mv if version is None else version
        head = {
            "type": "map",
            "count": int(len(xy)),
            "source_points": int(len(pts)),
            "map_version": mv,
            "key": key,
        }
        payload = xy.astype("<f4").tobytes() + rgb.tobytes()
        self.hub.post(Item("map", data=frame_bytes(head, payload)))
        self._seen("map", key)
        self._post_json(
            "map/status",
            {"ok": True, "count": int(len(xy)), "source_points": int(len(pts)), "map_version": mv},
            key,
        )
        return int(len(xy))
