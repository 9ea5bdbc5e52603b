"""drone_link on the bus: one :class:`DroneLink` per drone, each in its own key space.

Per drone ``{id}``:
- publishes ``DroneState`` at ``state_rate_hz`` on ``resight/drone/{id}/state`` (``stale`` set once no
  datagram arrived for ``stale_after_s``), ``DroneLinkStatus`` on ``…/link`` (periodically and at once
  when staleness changes), ``DroneVideoFrame`` on ``…/video``: every H.264 access unit as the drone
  sent it, undecoded, in order (``seq`` without gaps but for units dropped here, ``keyframe`` set on
  the units a decoder can start at); nothing here decodes the stream;
- answers ``…/video/latest`` queries (``Header`` → the newest picture as a JPEG ``DroneVideoFrame``,
  decoded on request from the units since the last key frame; an error reply before the first) for a
  consumer that needs one frame rather than the stream;
- answers ``DroneCommand`` queries on ``…/cmd`` with a ``DroneCommandAck`` when the command ended (also
  published on ``…/ack``); ``emergency`` bypasses everything, other commands run one at a time;
- reads the tracker's ``TrackedPose`` on ``…/pose`` for the geofence and ``MissionStatus`` as the
  mission's heartbeat; lands the drone when the mission side is silent beyond ``mission_silence_s``;
- keeps a hovering drone from the Tello's 15 s auto-land with a keep-alive every ``keepalive_period_s``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

from resight import video
from resight.bus import keys
from resight.bus.channels import FifoChannel, RingChannel
from resight.bus.node import Node
from resight.v1 import common_pb2, drone_pb2, mission_pb2, tracker_pb2

from resight_drone_link import pipeline, safety
from resight_drone_link.port import DjiTelloPort, TelloPort
from resight_drone_link.settings import DroneLinkSettings, DroneSpec

log = logging.getLogger(__name__)

Kind = drone_pb2.DroneCommand.Kind
Outcome = drone_pb2.DroneCommandAck.Outcome

PortFactory = Callable[[DroneSpec, DroneLinkSettings], TelloPort]


def kind_name(kind: int) -> str:
    """A command kind's name, or its number when it is none of ours (garbage, or a newer sender's):
    ``Kind.Name`` raises for those, which turned a refusal's acknowledgement into an error reply."""
    return Kind.Name(kind) if kind in Kind.values() else f"kind {kind}"  # type: ignore[arg-type]


def default_port(spec: DroneSpec, settings: DroneLinkSettings) -> TelloPort:
    return DjiTelloPort(
        spec.id,
        spec.host,
        spec.port,
        video_port=spec.video_port,
        stale_after_s=settings.stale_after_s,
        video_queue=settings.video_queue,
    )


class DroneLink:
    """Safety, keep-alive, watchdog and publishing for one drone behind a :class:`TelloPort`."""

    def __init__(self, node: Node, spec: DroneSpec, settings: DroneLinkSettings, port: TelloPort) -> None:
        self.node, self.spec, self.settings, self.port = node, spec, settings, port
        self.id = spec.id
        self.limits = settings.limits()
        self.flying = False
        self._busy = threading.Lock()
        self._busy_with = ""
        self._in_motion = False
        self._stop = threading.Event()
        self._abort_hover = threading.Event()
        self._last_mission_s = time.monotonic()
        self._last_send_s = time.monotonic()
        self._pose: tuple[tuple[float, float, float], float, float] | None = None  # position, yaw, t
        self._was_stale: bool | None = None
        self._threads: list[threading.Thread] = []
        # the units published since the last key frame (what "the latest frame" is decoded from)
        self._group: list[drone_pb2.DroneVideoFrame] = []
        self._group_lock = threading.Lock()
        self.connected = False
        self.intrinsics = settings.camera_intrinsics()
        # the motors' run time in the Tello's state (``time:``, whole seconds) and when it last changed:
        # a drone_link started while the drone flies learns it from there (see _follow_motors)
        self._motor_time_s: float | None = None
        self._motor_changed_t = 0.0
        self._motor_base_s: float | None = None  # the run time when we started looking (after our command)
        self._state_pub = node.publisher(keys.drone_state(self.id), drone_pb2.DroneState)
        self._link_pub = node.publisher(keys.drone_link(self.id), drone_pb2.DroneLinkStatus)
        self._video_pub = node.publisher(keys.drone_video(self.id), drone_pb2.DroneVideoFrame)
        self._ack_pub = node.publisher(keys.drone_ack(self.id), drone_pb2.DroneCommandAck, sensor=False)
        self._sent_pub = node.publisher(keys.drone_cmd_sent(self.id), drone_pb2.DroneCommand, sensor=False)

    # -- lifecycle --------------------------------------------------------------------------
    def start(self) -> None:
        reply = self.port.connect(self.settings.connect_state_timeout_s)
        self.connected = reply.outcome == "ok"
        if not self.connected:
            log.warning(
                "drone %s: connect: %s (%s); retrying every %g s, reported on %s",
                self.id,
                reply.outcome,
                reply.text,
                self.settings.reconnect_period_s,
                keys.drone_link(self.id),
            )
        elif self.settings.video:
            self._start_stream()
        self.node.queryable(keys.drone_cmd(self.id), drone_pb2.DroneCommand, self._on_command, capacity=16, workers=3)
        self.node.queryable(keys.drone_video_latest(self.id), common_pb2.Header, self._on_video_latest, capacity=8)
        self.node.queryable(keys.drone_video_group(self.id), common_pb2.Header, self._on_video_group, capacity=8)
        # every pose (30 Hz, a dict store each): none dropped when two come close together
        self.node.subscribe(keys.drone_pose(self.id), tracker_pb2.TrackedPose, self._on_pose, channel=RingChannel(8))
        self.node.subscribe(keys.MISSION_STATUS, mission_pb2.MissionStatus, self._on_mission, channel=FifoChannel(8))
        for name, target in (
            ("state", self._state_loop),
            ("guard", self._guard_loop),
            ("video", self._video_loop),
        ):
            t = threading.Thread(target=target, name=f"drone-{self.id}-{name}", daemon=True)
            t.start()
            self._threads.append(t)

    def close(self) -> None:
        self._stop.set()
        self._abort_hover.set()
        for t in self._threads:
            t.join(timeout=2.0)
        if self.flying:
            log.warning("drone %s: closing while flying; landing", self.id)
            self._send(safety.Plan("land", self.limits.land_timeout_s))
        self.port.close()

    # -- inputs -----------------------------------------------------------------------------
    def _on_pose(self, msg: tracker_pb2.TrackedPose, _key: str) -> None:
        p = msg.position_m
        if all(math.isfinite(v) for v in (p.x, p.y, p.z, msg.yaw_rad)) and not msg.lost:
            self._pose = ((p.x, p.y, p.z), msg.yaw_rad, time.monotonic())

    def _on_mission(self, _msg: mission_pb2.MissionStatus, _key: str) -> None:
        self._last_mission_s = time.monotonic()

    def context(self) -> safety.Context:
        now = time.monotonic()
        st = self.port.latest_state()
        stale = st is None or now - st[1] > self.settings.stale_after_s
        pose = self._pose
        return safety.Context(
            flying=self.flying,
            battery_pct=None if st is None or stale else st[0].battery_pct,
            state_stale=stale,
            position_m=pose[0] if pose else None,
            yaw_rad=pose[1] if pose else None,
            pose_age_s=now - pose[2] if pose else math.inf,
            height_m=math.nan if st is None or stale else st[0].height_m,
        )

    # -- commands ---------------------------------------------------------------------------
    def _ack(
        self,
        cmd: drone_pb2.DroneCommand,
        outcome: int,
        error: str = "",
        sent: str = "",
        duration_s: float = 0.0,
    ) -> drone_pb2.DroneCommandAck:
        ack = pipeline.ack_message(
            self.id, cmd, outcome, stamp_ns=time.time_ns(), error=error, sent=sent, duration_s=duration_s
        )
        self._ack_pub.put(ack)
        if outcome != Outcome.OUTCOME_OK:  # a refused or failed command, with its reason (about 1 Hz at most)
            log.info("drone %s: %s %s: %s", self.id, kind_name(cmd.kind), Outcome.Name(outcome), error)  # type: ignore[arg-type]
        return ack

    def _send(self, plan: safety.Plan) -> tuple[int, str, float]:
        """Send a planned SDK command; (outcome, error text, duration)."""
        assert plan.text is not None
        self._in_motion = True
        try:
            reply = self.port.control(plan.text, plan.timeout_s)
        finally:
            self._in_motion = False
            self._last_send_s = time.monotonic()
        outcome, error, self.flying = pipeline.outcome_of(plan, reply.outcome, reply.text, self.flying)
        return outcome, error, reply.duration_s

    def _on_command(self, cmd: drone_pb2.DroneCommand, _key: str) -> drone_pb2.DroneCommandAck:
        self._last_mission_s = time.monotonic()
        if cmd.drone_id and cmd.drone_id != self.id:
            return self._ack(cmd, Outcome.OUTCOME_REJECTED, f"command for drone {cmd.drone_id!r} sent to {self.id!r}")
        if cmd.kind == Kind.KIND_EMERGENCY:
            self._abort_hover.set()
            self.port.send_no_reply("emergency")
            self.flying = False
            log.warning("drone %s: EMERGENCY (motors off) requested by %r", self.id, cmd.operator or "?")
            return self._ack(cmd, Outcome.OUTCOME_OK, sent="emergency")
        if not self._busy.acquire(blocking=False):
            return self._ack(
                cmd,
                Outcome.OUTCOME_REJECTED,
                f"busy: {self._busy_with} still running (one command at a time; emergency always goes)",
            )
        try:
            self._busy_with = kind_name(cmd.kind)
            try:
                plan = safety.plan(cmd, self.context(), self.limits)
            except safety.Rejected as exc:
                return self._ack(cmd, Outcome.OUTCOME_REJECTED, str(exc))
            if plan.text is None:  # hover: stay, the guard thread keeps the drone from auto-landing
                self._abort_hover.clear()
                t0 = time.monotonic()
                aborted = self._abort_hover.wait(plan.hover_s)
                dt = time.monotonic() - t0
                if aborted:
                    return self._ack(cmd, Outcome.OUTCOME_FAILED, "hover interrupted", duration_s=dt)
                return self._ack(cmd, Outcome.OUTCOME_OK, duration_s=dt)
            sent = drone_pb2.DroneCommand()
            sent.CopyFrom(cmd)
            sent.header.stamp_ns = time.time_ns()
            self._sent_pub.put(sent)
            outcome, error, dt = self._send(plan)
            if outcome == Outcome.OUTCOME_OK and plan.text == "streamon":
                self.port.start_video()
            return self._ack(cmd, outcome, error, sent=plan.text, duration_s=dt)
        finally:
            self._busy_with = ""
            self._busy.release()

    # -- periodic ---------------------------------------------------------------------------
    def state_message(self) -> drone_pb2.DroneState:
        now = time.monotonic()
        st = self.port.latest_state()
        bad = self.port.stats().bad_datagrams
        if st is None:
            return pipeline.state_message(
                self.id, None, flying=self.flying, stale=True, stamp_ns=time.time_ns(), bad_datagrams=bad
            )
        s, t = st
        return pipeline.state_message(
            self.id,
            s,
            flying=self.flying,
            stale=now - t > self.settings.stale_after_s,
            stamp_ns=time.time_ns() - int((now - t) * 1e9),  # time of the datagram
            bad_datagrams=bad,
        )

    def link_message(self) -> drone_pb2.DroneLinkStatus:
        st = self.port.latest_state()
        stats = self.port.stats()
        age = math.inf if st is None else time.monotonic() - st[1]
        return drone_pb2.DroneLinkStatus(
            header=common_pb2.Header(stamp_ns=time.time_ns(), frame_id=f"drone/{self.id}/body"),
            drone_id=self.id,
            connected=self.connected,
            state_stale=age > self.settings.stale_after_s,
            state_age_s=age if math.isfinite(age) else -1.0,
            bad_datagrams=stats.bad_datagrams,
            bad_replies=stats.bad_replies,
            last_error=stats.last_error,
            flying=self.flying,
        )

    def _state_loop(self) -> None:
        period = 1.0 / self.settings.state_rate_hz
        link_every = max(1, round(self.settings.state_rate_hz / self.settings.link_status_rate_hz))
        n = 0
        next_t = time.monotonic()
        while not self._stop.is_set():
            self._follow_motors()
            msg = self.state_message()
            self._state_pub.put(msg)
            if msg.stale != self._was_stale or n % link_every == 0:
                if msg.stale and self._was_stale is False:
                    log.warning(
                        "drone %s: state stale (no datagram for > %.2f s)",
                        self.id,
                        self.settings.stale_after_s,
                    )
                self._was_stale = msg.stale
                self._link_pub.put(self.link_message())
            n += 1
            next_t += period
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    def _follow_motors(self) -> None:
        """Flying or not from the motors' run time when our own record cannot know it: a drone_link
        (re)started while the drone flies sees the time advance (flying, so the keep-alive and the
        commands go on), and a drone that came down by itself (its 15 s auto-land, a low battery) stops
        it for longer than ``motor_stop_s`` while we think it flies, and reads a height (``h:``, from its
        take-off point) below ``landed_below_m``, is on the ground."""
        st = self.port.latest_state()
        if st is None or not math.isfinite(st[0].flight_time_s):
            return
        s, t = st
        if time.monotonic() - t > self.settings.stale_after_s:
            return  # no news: nothing to tell from a time that does not move
        now = time.monotonic()
        if self._in_motion:  # our own command decides (a landing's motors run to its end): look afresh after
            self._motor_base_s = None
            return
        if self._motor_base_s is None:
            self._motor_base_s = s.flight_time_s
        before, self._motor_time_s = self._motor_time_s, s.flight_time_s
        if before is None or s.flight_time_s != before:
            self._motor_changed_t = now
            # two whole seconds more than when we started looking: running (one more can be the last
            # second of a landing that just ended)
            if not self.flying and s.flight_time_s >= self._motor_base_s + 2.0:
                log.warning("drone %s: its motors run (time %.0f s): flying", self.id, s.flight_time_s)
                self.flying = True
            return
        # and low: a drone hovering at 0.8 m whose state's clock stalls (a simulator behind real time) is
        # not taken for landed
        low = math.isfinite(s.height_m) and s.height_m < self.settings.landed_below_m
        if self.flying and low and now - self._motor_changed_t > self.settings.motor_stop_s:
            log.warning(
                "drone %s: its motors have not run for %.1f s (time %.0f s): on the ground",
                self.id,
                now - self._motor_changed_t,
                s.flight_time_s,
            )
            self.flying = False

    def _reconnect(self) -> None:
        """Send ``command`` again (the drone came up after us, or its first answer was lost)."""
        if not self._busy.acquire(blocking=False):
            return
        try:
            self._busy_with = "connect"
            reply = self.port.connect(self.settings.connect_state_timeout_s)
            self.connected = reply.outcome == "ok"
            if self.connected:
                log.info("drone %s: connected", self.id)
            else:
                log.debug("drone %s: connect: %s (%s)", self.id, reply.outcome, reply.text)
        finally:
            self._busy_with = ""
            self._busy.release()
        if self.connected:
            self._link_pub.put(self.link_message())
            if self.settings.video:
                self._start_stream()

    def _check_lost(self) -> None:
        """A landed drone whose state stopped for ``reconnect_after_stale_s`` (power-cycled, out of
        Wi-Fi) has left SDK mode: mark it disconnected so ``command`` is sent again."""
        st = self.port.latest_state()
        age = math.inf if st is None else time.monotonic() - st[1]
        if age > self.settings.reconnect_after_stale_s:
            log.warning("drone %s: no state for %.1f s; reconnecting", self.id, age)
            self.connected = False
            self._link_pub.put(self.link_message())

    def _start_stream(self) -> None:
        r = self.port.control("streamon", 5.0)
        if r.outcome == "ok":
            self.port.start_video()
        else:
            log.warning("drone %s: streamon: %s %s", self.id, r.outcome, r.text)

    def _guard_loop(self) -> None:
        """Reconnect while not connected (or landed and silent), keep-alive while flying idle, and the
        mission-silence watchdog."""
        next_connect_s = time.monotonic() + self.settings.reconnect_period_s
        while not self._stop.wait(0.1):
            if not self.connected:
                if time.monotonic() >= next_connect_s:
                    self._reconnect()
                    next_connect_s = time.monotonic() + self.settings.reconnect_period_s
                continue
            if not self.flying:
                self._check_lost()
                continue
            now = time.monotonic()
            if self.settings.mission_watchdog and now - self._last_mission_s > self.settings.mission_silence_s:
                log.warning(
                    "drone %s: no command or mission status for %.1f s; landing",
                    self.id,
                    now - self._last_mission_s,
                )
                self._abort_hover.set()
                with self._busy:
                    self._busy_with = "watchdog landing"
                    outcome, error, _dt = self._send(safety.Plan("land", self.limits.land_timeout_s))
                    self._busy_with = ""
                if outcome != Outcome.OUTCOME_OK:
                    log.error("drone %s: watchdog landing failed: %s", self.id, error)
                self._last_mission_s = time.monotonic()
                continue
            if not self._in_motion and now - self._last_send_s > self.settings.keepalive_period_s:
                reply = self.port.control(self.settings.keepalive_command, 3.0)
                self._last_send_s = time.monotonic()
                if reply.outcome != "ok":
                    log.warning(
                        "drone %s: keep-alive %r: %s %s",
                        self.id,
                        self.settings.keepalive_command,
                        reply.outcome,
                        reply.text,
                    )

    def _video_loop(self) -> None:
        """Every access unit, in order, published as it came (no decoding, no copy of the picture)."""
        while not self._stop.is_set():
            unit = self.port.next_unit(0.25)
            if unit is None:
                continue
            msg = pipeline.h264_message(
                self.id, unit.seq, unit.data, self.intrinsics, keyframe=unit.keyframe, stamp_ns=unit.stamp_ns
            )
            self._video_pub.put(msg)
            with self._group_lock:
                if unit.keyframe:
                    self._group = []
                if self._group and (
                    self._group[-1].seq + 1 != unit.seq or len(self._group) >= self.settings.max_group_units
                ):
                    self._group = []  # a unit lost (or a group too long): nothing decodes until a key frame
                if unit.keyframe or self._group:
                    self._group.append(msg)

    def _on_video_group(self, _ask: common_pb2.Header, _key: str) -> drone_pb2.DroneVideoGroup:
        """The units since the last key frame, undecoded (a consumer catching up mid-group)."""
        with self._group_lock:
            group = list(self._group)
        if not group:
            raise ValueError(f"no video group yet from drone {self.id}: waiting for a key frame")
        return drone_pb2.DroneVideoGroup(
            header=common_pb2.Header(stamp_ns=time.time_ns()), drone_id=self.id, frames=group
        )

    def _on_video_latest(self, _ask: common_pb2.Header, _key: str) -> drone_pb2.DroneVideoFrame:
        with self._group_lock:
            group = list(self._group)
        pic = video.decode_group([(int(m.seq), m.image.data) for m in group]) if group else None
        if pic is None:
            if not self.settings.video:
                why = "video is off (RESIGHT_DRONE_LINK_VIDEO=false)"
            elif not self.connected:
                why = "not connected to the drone"
            elif not group:
                why = "waiting for a key frame (none yet, or a unit was lost since the last)"
            else:
                why = f"the {len(group)} units since the last key frame did not decode"
            raise ValueError(f"no video frame yet from drone {self.id}: {why}")
        last = next(m for m in reversed(group) if m.seq == pic.seq)
        if (pic.width, pic.height) != (self.intrinsics.width, self.intrinsics.height):
            raise ValueError(
                f"drone {self.id}'s video decodes to {pic.width}x{pic.height}, not the configured "
                f"{self.intrinsics.width}x{self.intrinsics.height} (RESIGHT_DRONE_LINK_CAMERA_WIDTH_PX/HEIGHT_PX)"
            )
        return pipeline.video_message(
            self.id,
            int(last.seq),
            pic.rgb(),
            self.intrinsics,
            stamp_ns=last.header.stamp_ns,
            encoding="jpeg",
            jpeg_quality=self.settings.jpeg_quality,
        )


class DroneLinkService:
    """Every configured drone, each through its own port and key space."""

    def __init__(self, node: Node, settings: DroneLinkSettings, port_factory: PortFactory = default_port) -> None:
        self.node, self.settings, self.port_factory = node, settings, port_factory
        self.links: dict[str, DroneLink] = {}

    def start(self) -> None:
        for spec in self.settings.drones:
            link = DroneLink(self.node, spec, self.settings, self.port_factory(spec, self.settings))
            link.start()
            self.links[spec.id] = link

    def close(self) -> None:
        for link in self.links.values():
            link.close()

    def health_counters(self) -> dict[str, float]:
        """Over every drone: state datagrams and replies that did not parse (garbage is counted here and
        warned once), receiver restarts, and the video receiver's counters (``video.garbage``: datagram
        runs that are not H.264)."""
        out: dict[str, float] = {}
        for link in self.links.values():
            st = link.port.stats()
            counters = {
                "link.bad_datagrams": float(st.bad_datagrams),
                "link.bad_replies": float(st.bad_replies),
                "link.state_restarts": float(st.state_restarts),
            }
            video_stats = getattr(link.port, "video_stats", None)  # DjiTelloPort's; not every TelloPort has one
            if callable(video_stats):
                counters.update(video_stats())
            for k, v in counters.items():
                out[k] = out.get(k, 0.0) + v
        return out
