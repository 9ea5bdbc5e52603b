"""The mission on the bus: the state machine driven by live telemetry, commanding drone_link.

Inputs: ``drone/{id}/state`` (DroneState), ``drone/{id}/pose`` (TrackedPose, the tracker's fused
pose), ``drone/{id}/video`` (DroneVideoFrame, for the pre-flight match and the scene capture),
``rover/{id}/pose`` (RoverPose, where the deck is), ``rover/{id}/detection`` (DroneDetection),
``map/stats`` (MapStats). Operator: queryable ``mission/cmd`` (MissionCommand → MissionCommandAck).
Outputs: ``mission/status`` (MissionStatus) on every transition and at ``status_rate_hz``; drone
commands as queries on ``drone/{id}/cmd`` (one in flight at a time, answered when it ends); the
captured scene as a MapKeyframe query on ``map/keyframe``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from resight import geometry
from resight.bus import keys
from resight.bus.node import Node, RequestError
from resight.render.wire import map_from_answer, whole_map_query
from resight.v1 import common_pb2, drone_pb2, map_pb2, mission_pb2, rover_pb2, tracker_pb2

from resight_mission.harness import mission_config
from resight_mission.machine import Action, MissionMachine, Observation, State
from resight_mission.preflight import preflight
from resight_mission.settings import MissionSettings

log = logging.getLogger(__name__)

Outcome = drone_pb2.DroneCommandAck.Outcome


@dataclass
class _Latest:
    state: drone_pb2.DroneState | None = None
    state_t: float = -math.inf
    pose: tracker_pb2.TrackedPose | None = None
    pose_t: float = -math.inf
    video: drone_pb2.DroneVideoFrame | None = None
    rover: rover_pb2.RoverPose | None = None
    detection_t: float = -math.inf
    map_points: int = 0


class MissionService:
    def __init__(self, node: Node, settings: MissionSettings) -> None:
        self.node, self.s = node, settings
        self.machine = MissionMachine(
            mission_config(settings.profile, rover_drive_m=settings.rover_drive_m), drone_id=settings.drone_id
        )
        self.mission_id = ""
        self._latest = _Latest()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._busy = False
        self._outcome: str | None = None
        self._preflight: tuple[bool, str] | None = None
        self._scene: bool | None = None
        self._rover_until = 0.0  # a drive of ours is under way until (monotonic s)
        self._t0 = time.monotonic()
        self._status = node.publisher(keys.MISSION_STATUS, mission_pb2.MissionStatus, sensor=False)
        self._thread = threading.Thread(target=self._loop, name="mission", daemon=True)
        T_deck = geometry.make_T(np.eye(3), settings.deck_in_base_m)
        self._T_base_deck = T_deck
        self._T_base_seat = geometry.make_T(np.eye(3), settings.seat_in_base_m)
        self._T_body_camera = geometry.make_T(geometry.R_BODY_CAMERA, settings.drone_camera_in_body_m)

    # -- wiring -------------------------------------------------------------------------------------
    def start(self) -> None:
        d, r = self.s.drone_id, self.s.rover_id
        self.node.subscribe(keys.drone_state(d), drone_pb2.DroneState, self._on_state)
        self.node.subscribe(keys.drone_pose(d), tracker_pb2.TrackedPose, self._on_pose)
        self.node.subscribe(keys.drone_video(d), drone_pb2.DroneVideoFrame, self._on_video)
        self.node.subscribe(keys.rover_pose(r), rover_pb2.RoverPose, self._on_rover)
        self.node.subscribe(keys.rover_detection(r), tracker_pb2.DroneDetection, self._on_detection)
        self.node.subscribe(keys.MAP_STATS, map_pb2.MapStats, self._on_stats)
        self.node.queryable(keys.MISSION_CMD, mission_pb2.MissionCommand, self._on_command)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=3.0)

    def _on_state(self, m: drone_pb2.DroneState, _k: str) -> None:
        with self._lock:
            self._latest.state, self._latest.state_t = m, time.monotonic()

    def _on_pose(self, m: tracker_pb2.TrackedPose, _k: str) -> None:
        with self._lock:
            self._latest.pose, self._latest.pose_t = m, time.monotonic()

    def _on_video(self, m: drone_pb2.DroneVideoFrame, _k: str) -> None:
        with self._lock:
            self._latest.video = m

    def _on_rover(self, m: rover_pb2.RoverPose, _k: str) -> None:
        with self._lock:
            self._latest.rover = m

    def _on_detection(self, m: tracker_pb2.DroneDetection, _k: str) -> None:
        if m.detected:
            with self._lock:
                self._latest.detection_t = time.monotonic()

    def _on_stats(self, m: map_pb2.MapStats, _k: str) -> None:
        with self._lock:
            self._latest.map_points = int(m.points)

    def _on_command(self, cmd: mission_pb2.MissionCommand, _k: str) -> mission_pb2.MissionCommandAck:
        if cmd.drone_ids and self.s.drone_id not in cmd.drone_ids:
            raise ValueError(f"unknown drone id(s) {list(cmd.drone_ids)}: this mission flies drone {self.s.drone_id}")
        with self._lock:
            obs = self._observe(consume=False)
            ok, why = self.machine.request(cmd.kind, obs)
            if ok and cmd.kind == mission_pb2.MissionCommand.KIND_START:
                self.mission_id = uuid.uuid4().hex[:12]
                self._preflight, self._scene = None, None
        log.info(
            "operator %r: %s → %s",
            cmd.operator or "?",
            mission_pb2.MissionCommand.Kind.Name(cmd.kind),
            "accepted" if ok else f"refused: {why}",
        )
        return mission_pb2.MissionCommandAck(
            header=common_pb2.Header(stamp_ns=time.time_ns()),
            request_id=cmd.request_id,
            accepted=ok,
            error=why,
            mission_id=self.mission_id,
        )

    # -- observation ----------------------------------------------------------------------------------
    def _deck(self) -> tuple[np.ndarray, float]:
        rover = self._latest.rover
        T_wb = (
            geometry.pose_to_T(rover.T_world_base)
            if rover is not None and rover.HasField("T_world_base")
            else np.eye(4)
        )
        T = T_wb @ self._T_base_deck
        return T[:3, 3].copy(), geometry.yaw_of(T)

    def _observe(self, consume: bool = True) -> Observation:
        now = time.monotonic()
        L = self._latest
        st = L.state
        pose = L.pose if now - L.pose_t < self.s.pose_timeout_s else None
        deck, deck_yaw = self._deck()
        sigma = math.inf
        pos = None
        yaw = 0.0
        lost = pose is None
        if pose is not None:
            pos = geometry.from_vec3(pose.position_m)
            yaw = pose.yaw_rad
            cov = np.asarray(pose.covariance, dtype=np.float64)
            sigma = math.sqrt(float(np.max(np.diag(cov.reshape(3, 3))))) if cov.size == 9 else math.inf
            lost = pose.lost
        outcome = self._outcome
        if consume:
            self._outcome = None
        pf = self._preflight
        return Observation(
            t_s=now - self._t0,
            flying=bool(st.flying) if st is not None else False,
            tof_m=float(st.tof_m) if st is not None else math.nan,
            battery_pct=float(st.battery_pct) if st is not None else 0.0,
            link_ok=st is not None and not st.stale and now - L.state_t < self.s.state_timeout_s,
            position_m=pos,
            yaw_rad=yaw,
            sigma_m=sigma,
            tracking_lost=lost,
            deck_m=deck,
            deck_yaw_rad=deck_yaw,
            command_busy=self._busy,
            last_outcome=outcome,
            rover_sees_drone=now - L.detection_t < 1.0,
            map_points=L.map_points,
            preflight_ok=None if pf is None else pf[0],
            preflight_reason="" if pf is None else pf[1],
            scene_sent=self._scene,
            rover_moving=time.monotonic() < self._rover_until,
        )

    # -- acting ---------------------------------------------------------------------------------------
    def _background(self, name: str, fn: Callable[[], None]) -> None:
        threading.Thread(target=fn, name=name, daemon=True).start()

    def _do(self, a: Action) -> None:
        if a.kind == "drone" and a.command is not None:
            cmd = a.command
            if cmd.kind == drone_pb2.DroneCommand.KIND_EMERGENCY:
                self._background("emergency", lambda: self._send(cmd))
                return
            self._busy = True
            self._background("drone-cmd", lambda: self._send(cmd))
        elif a.kind == "preflight":
            self._background("preflight", self._run_preflight)
        elif a.kind == "capture":
            self._background("capture", self._capture)
        elif a.kind == "rover" and a.rover_twist is not None:
            v, w, duration = a.rover_twist
            self._rover_until = time.monotonic() + duration + 1.0  # + the base coming to rest
            self._background("rover-cmd", lambda: self._drive(v, w, duration))

    def _drive(self, linear_mps: float, angular_radps: float, duration_s: float) -> None:
        """III.C: the rover drives on while the drone is away (RoverCommand to rover_sensing's base)."""
        cmd = rover_pb2.RoverCommand(
            header=common_pb2.Header(stamp_ns=time.time_ns()),
            rover_id=self.s.rover_id,
            request_id=uuid.uuid4().hex,
            linear_mps=linear_mps,
            angular_radps=angular_radps,
            duration_s=duration_s,
            operator="mission",
        )
        try:
            ack = self.node.request(keys.rover_cmd(self.s.rover_id), cmd, rover_pb2.RoverCommandAck, timeout_s=5.0)
            if not ack.accepted:
                log.warning("rover refused the drive: %s", ack.error)
                self._rover_until = 0.0
        except RequestError as exc:
            log.warning("rover drive: no answer from rover_sensing: %s", exc)
            self._rover_until = 0.0

    def _send(self, cmd: drone_pb2.DroneCommand) -> None:
        cmd.header.stamp_ns = time.time_ns()
        timeout = (
            self.s.command_margin_s
            + 3.0
            * max(
                cmd.distance_m,
                float(np.linalg.norm([cmd.target_m.x, cmd.target_m.y, cmd.target_m.z])),
                abs(cmd.angle_rad),
                cmd.duration_s,
            )
            + 20.0
        )
        try:
            ack = self.node.request(keys.drone_cmd(self.s.drone_id), cmd, drone_pb2.DroneCommandAck, timeout_s=timeout)
            outcome = "ok" if ack.outcome == Outcome.OUTCOME_OK else f"{Outcome.Name(ack.outcome)}: {ack.error}"
        except RequestError as exc:
            outcome = f"no answer from drone_link: {exc}"
        with self._lock:
            self._outcome, self._busy = outcome, False

    def _run_preflight(self) -> None:
        try:
            ans = self.node.request(keys.MAP_QUERY, whole_map_query(), map_pb2.MapAnswer, timeout_s=20.0)
            pmap = map_from_answer(ans)
            with self._lock:
                video, rover = self._latest.video, self._latest.rover
            if video is None:
                raise ValueError("no drone video frame yet")
            image = np.asarray(geometry.image_array(video.image), dtype=np.uint8)
            T_wb = geometry.pose_to_T(rover.T_world_base) if rover is not None else np.eye(4)
            intr = video.intrinsics
            res = preflight(image, pmap, T_wb @ self._T_base_seat, self._T_body_camera, intr)
            result = (res.ok, res.reason)
        except (RequestError, ValueError) as exc:
            result = (False, str(exc))
        with self._lock:
            self._preflight = result

    def _capture(self) -> None:
        with self._lock:
            video, pose = self._latest.video, self._latest.pose
        ok = False
        if video is not None and pose is not None:
            T_wc = geometry.pose_to_T(pose.T_world_body) @ self._T_body_camera
            kf = map_pb2.MapKeyframe(
                header=common_pb2.Header(stamp_ns=time.time_ns(), frame_id="world"),
                keyframe_id=f"drone-{self.s.drone_id}-{self.mission_id}-{time.time_ns()}",
                vehicle_id=f"drone/{self.s.drone_id}",
                source=map_pb2.MapKeyframe.SOURCE_DRONE,
                T_world_camera=geometry.T_to_pose(T_wc),
                intrinsics=video.intrinsics,
                color=video.image,
            )
            try:
                ack = self.node.request(keys.MAP_KEYFRAME, kf, map_pb2.KeyframeAck, timeout_s=10.0)
                ok = ack.stored
            except RequestError as exc:
                log.warning("scene capture not stored: %s", exc)
        with self._lock:
            self._scene = ok

    # -- the loop -------------------------------------------------------------------------------------
    def status(self) -> mission_pb2.MissionStatus:
        m = self.machine
        return mission_pb2.MissionStatus(
            header=common_pb2.Header(stamp_ns=time.time_ns()),
            mission_id=self.mission_id,
            state=m.state.value,
            reason=m.history[-1].reason if m.history else "",
            active=m.state not in (State.IDLE, State.LANDED, State.FAILED, State.ABORTED),
            history=[
                mission_pb2.MissionTransition(
                    stamp_ns=int(t.t_s * 1e9),
                    from_state=t.from_state.value,
                    to_state=t.to_state.value,
                    reason=t.reason,
                    drone_id=m.drone_id,
                )
                for t in m.history
            ],
            drone_id=m.drone_id,
            landed=m.state == State.LANDED,
            landing_error_m=math.nan,
        )

    def _loop(self) -> None:
        period = 1.0 / self.s.rate_hz
        next_status = 0.0
        seen = 0
        while not self._stop.wait(period):
            with self._lock:
                obs = self._observe()
                actions = self.machine.step(obs)
                changed = len(self.machine.history) != seen
                seen = len(self.machine.history)
            for a in actions:
                self._do(a)
            now = time.monotonic()
            if changed or now >= next_status:
                if changed:
                    t = self.machine.history[-1]
                    log.info("mission %s: %s → %s (%s)", self.mission_id, t.from_state, t.to_state, t.reason)
                self._status.put(self.status())
                next_status = now + 1.0 / self.s.status_rate_hz
