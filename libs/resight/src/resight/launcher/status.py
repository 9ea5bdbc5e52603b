"""Who is alive on the bus: liveliness tokens plus the services' 1 Hz ServiceHealth heartbeats; and
whether the stack is ready for a mission (:mod:`resight.readiness`: map stats, drone state and rover
poses heard in the same window)."""

from __future__ import annotations

import dataclasses
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import zenoh

from resight import readiness
from resight.bus import codec, keys
from resight.bus.node import Node
from resight.v1 import drone_pb2, health_pb2, map_pb2, rover_pb2


@dataclass
class ServiceStatus:
    service: str
    instance: str
    alive: bool = False
    health: health_pb2.ServiceHealth | None = None

    def to_json(self) -> dict[str, Any]:
        h = self.health
        return {
            "service": self.service,
            "instance": self.instance,
            "alive": self.alive,
            "pid": h.pid if h else None,
            "host": h.host if h else None,
            "uptime_s": round(h.uptime_s, 3) if h else None,
            "cpu_pct": round(h.cpu_pct, 2) if h else None,
            "rss_mb": round(h.rss_mb, 2) if h else None,
            "status": h.status if h else None,
            "rates": [
                {
                    "key": r.key,
                    "outgoing": r.outgoing,
                    "rate_hz": round(r.rate_hz, 3),
                    "count": r.count,
                    "bytes": r.bytes,
                    "dropped": r.dropped,
                    "rejected": r.rejected,
                }
                for r in (h.rates if h else [])
            ],
        }


@dataclass
class StackStatus:
    router: str
    routers_reachable: int
    services: list[ServiceStatus] = field(default_factory=list)
    heard: readiness.Heard = field(default_factory=readiness.Heard)
    drone_id: str = "0"
    rover_id: str = "0"

    @property
    def waiting_for(self) -> list[str]:
        """What a mission of ``drone_id`` still waits for ([] = ready; see :mod:`resight.readiness`)."""
        h = dataclasses.replace(self.heard, alive={s.service for s in self.services if s.alive})
        h.video_frames = dict(h.video_frames)
        drone_video = keys.drone_video(self.drone_id)
        for s in self.services:
            if s.service == "drone_link" and s.health is not None:
                rates = [(r.key, r.outgoing, r.count) for r in s.health.rates]
                h.video_frames[self.drone_id] = max(
                    h.video_frames.get(self.drone_id, 0), readiness.video_frames(rates, drone_video)
                )
        return readiness.waiting_for(h, self.drone_id, self.rover_id)

    def to_json(self) -> dict[str, Any]:
        waiting = self.waiting_for
        return {
            "router": self.router,
            "routers_reachable": self.routers_reachable,
            "services": [s.to_json() for s in self.services],
            "ready": not waiting,
            "waiting_for": waiting,
        }


def collect(node: Node, wait_s: float = 1.5, drone_id: str = "0", rover_id: str = "0") -> StackStatus:
    """Liveliness get on ``resight/alive/**`` and the heartbeats heard within ``wait_s`` seconds (and
    what a mission waits for: map stats, drone state, rover poses heard in the same time)."""
    found: dict[tuple[str, str], ServiceStatus] = {}
    lock = threading.Lock()
    prefix = node.settings.key_prefix
    heard = readiness.Heard()

    def on_map(sample: zenoh.Sample) -> None:
        try:
            m = codec.decode(sample.payload.to_bytes(), sample.encoding, map_pb2.MapStats)
        except codec.DecodeError:
            return
        with lock:
            heard.map_points = int(m.points)

    def on_state(sample: zenoh.Sample) -> None:
        try:
            m = codec.decode(sample.payload.to_bytes(), sample.encoding, drone_pb2.DroneState)
            _kind, vid, _topic = keys.parse_vehicle(str(sample.key_expr), prefix)
        except (codec.DecodeError, keys.KeyError_):
            return
        with lock:
            if not m.stale:
                heard.fresh_state.add(vid)
            (heard.flying.add if m.flying else heard.flying.discard)(vid)

    def on_rover(sample: zenoh.Sample) -> None:
        try:
            codec.decode(sample.payload.to_bytes(), sample.encoding, rover_pb2.RoverPose)
            _kind, vid, _topic = keys.parse_vehicle(str(sample.key_expr), prefix)
        except (codec.DecodeError, keys.KeyError_):
            return
        with lock:
            heard.rover_pose.add(vid)

    def entry(service: str, instance: str) -> ServiceStatus:
        with lock:
            return found.setdefault((service, instance), ServiceStatus(service, instance))

    def on_health(sample: zenoh.Sample) -> None:
        try:
            h = codec.decode(sample.payload.to_bytes(), sample.encoding, health_pb2.ServiceHealth)
        except codec.DecodeError:
            return
        e = entry(h.service, h.instance)
        with lock:
            e.health = h

    sub = node.session.declare_subscriber(node.key(keys.HEALTH_ALL), on_health)
    others = [
        node.session.declare_subscriber(node.key(expr), handler)
        for expr, handler in (
            (keys.MAP_STATS, on_map),
            (keys.vehicle_any("drone", "state"), on_state),
            (keys.vehicle_any("rover", "pose"), on_rover),
        )
    ]
    t0 = time.monotonic()
    try:
        for reply in node.session.liveliness().get(node.key(keys.ALIVE_ALL), timeout=min(wait_s, 5.0)):
            if reply.ok is None:
                continue
            key = keys.without_prefix(prefix, str(reply.ok.key_expr))
            try:
                service, instance = keys.parse_alive(key)
            except keys.KeyError_:
                continue
            entry(service, instance).alive = True
        remaining = wait_s - (time.monotonic() - t0)
        if remaining > 0:
            time.sleep(remaining)
    finally:
        for s in [sub, *others]:
            s.undeclare()  # type: ignore[no-untyped-call]
    routers = list(node.session.info.routers_zid())
    endpoint = ", ".join(node.settings.connect)
    with lock:
        services = sorted(found.values(), key=lambda s: (s.service, s.instance))
        return StackStatus(
            router=endpoint,
            routers_reachable=len(routers),
            services=services,
            heard=heard,
            drone_id=drone_id,
            rover_id=rover_id,
        )


def format_table(status: StackStatus) -> str:
    lines = [f"router {status.router} ({status.routers_reachable} reachable)"]
    w = max([5] + [len(s.instance) for s in status.services])  # a launcher's id is its host's name
    header = f"{'service':<16} {'inst':<{w}} {'alive':<6} {'pid':>7} {'up_s':>8} {'cpu%':>6} {'rss_mb':>7}  rates"
    lines.append(header)
    for s in status.services:
        j = s.to_json()
        rates = ", ".join(f"{'>' if r['outgoing'] else '<'}{r['key']} {r['rate_hz']:.1f} Hz" for r in j["rates"])
        lines.append(
            f"{s.service:<16} {s.instance:<{w}} {'yes' if s.alive else 'no':<6} {_n(j['pid']):>7} "
            f"{_n(j['uptime_s'], '.1f'):>8} {_n(j['cpu_pct'], '.1f'):>6} {_n(j['rss_mb'], '.0f'):>7}  {rates}"
        )
    lines.append(f"drone {status.drone_id}: {readiness.summary(status.waiting_for)}")
    return "\n".join(lines)


def _n(value: object, fmt: str = "") -> str:
    return "-" if value is None else format(value, fmt)


def wait_spares(node: Node, want: int, timeout_s: float = 90.0) -> float | None:
    """Until the launcher says ``want`` standby processes are ready (``launcher.spares_ready`` in its
    heartbeat; see :mod:`resight.launcher.supervisor`) or ``timeout_s`` passed; the last count heard."""
    deadline = time.monotonic() + timeout_s
    ready: float | None = None
    while True:
        for st in collect(node, wait_s=1.2).services:
            if st.service == "launcher" and st.health is not None:
                ready = st.health.counters.get("launcher.spares_ready")
        if (ready is not None and ready >= want) or time.monotonic() > deadline:
            return ready
