"""The mission on the bus: the state machine driven by live telemetry, commanding drone_link.

Inputs: ``drone/{id}/state`` (DroneState), ``drone/{id}/pose`` (TrackedPose, the tracker's fused
pose), ``rover/{id}/pose`` (RoverPose, where the deck is), ``rover/{id}/detection`` (DroneDetection),
``map/stats`` (MapStats). Operator: queryable ``mission/cmd`` (MissionCommand → MissionCommandAck).
The drone's video is not subscribed to: when a frame is needed (a start, the pre-flight match, the scene
capture) the newest one is asked of drone_link on ``drone/{id}/video/latest`` (Header → DroneVideoFrame).
Outputs: ``mission/status`` (MissionStatus) on every transition and at ``status_rate_hz``; drone
commands as queries on ``drone/{id}/cmd`` (one in flight at a time, answered when it ends); the
pre-flight's seat estimate as ``Handover`` on ``drone/{id}/handover`` (the tracker starts from it);
the captured scene as a MapKeyframe query on ``map/keyframe``; rover drives as RoverCommand queries.

Everything between input and output is :class:`resight_mission.pipeline.MissionPipeline`; this module
decodes, calls it, and carries out what it asks (queries on their own threads).

The mission survives its process: after every step that changed it, the pipeline's checkpoint is
written to ``$RESIGHT_RUN_DIR/mission-{drone}.json`` (atomically: a new file renamed over the old), and a
service that starts where a checkpoint of a mission in flight lies goes on with it (same mission id,
same state, same plan; what was in flight is asked again, see :meth:`MissionMachine.restore`).

Several drones on one rover (``drone_ids``): a :class:`DroneMission` per drone (its own pipeline, loop,
checkpoint and hand-over), the rover's deck the shared resource: one drone on it at a time. A drone off
the deck waits at its waiting place (``wait_places``); its START is a mission from the floor (the
pre-flight from the waiting place, the tracker's hand-over from the pre-flight's pose, the landing on
the deck), refused while another drone holds the deck; ``PARK`` flies the drone on the deck to its
waiting place and lands it there (status ``PARKING`` → ``PARKED``) so another can come. One drone flies
at a time. Where each drone is (on the deck, or where it waits) is kept in its checkpoint.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from resight import geometry, paths, vehicles
from resight.bus import keys
from resight.bus.node import Node, RequestError
from resight.render.wire import map_from_answer, whole_map_query
from resight.v1 import common_pb2, drone_pb2, map_pb2, mission_pb2, rover_pb2, tracker_pb2

from resight_mission import park
from resight_mission.machine import Action, State, mission_config
from resight_mission.pipeline import F64, MissionPipeline, MissionSetup
from resight_mission.settings import MissionSettings

log = logging.getLogger(__name__)

M = TypeVar("M")


def kind_name(kind: int) -> str:
    """A mission command kind's name, or its number when it is none of ours (``Kind.Name`` raises on those:
    the refusal's acknowledgement became an error reply)."""
    Kind = mission_pb2.MissionCommand.Kind
    return Kind.Name(kind) if kind in Kind.values() else f"kind {kind}"  # type: ignore[arg-type]


class DroneMission:
    """One drone's mission: its pipeline, loop thread, checkpoint and hand-over (see the module's doc)."""

    def __init__(self, node: Node, settings: MissionSettings, drone_id: str, on_deck: bool) -> None:
        self.node, self.s, self.drone_id = node, settings, drone_id
        # a drone of several: where it came down is where its next mission starts (one drone alone keeps
        # starting from the deck, as a world reset puts it back there)
        self.follows_place = len(settings.fleet()) > 1
        self.pipeline = MissionPipeline(
            mission_config(
                settings.profile, rover_drive_m=settings.rover_drive_m, link_silence_s=settings.state_timeout_s
            ),
            MissionSetup(
                drone_id=drone_id,
                rover_id=settings.rover_id,
                T_base_deck=geometry.make_T(np.eye(3), settings.deck_in_base_m),
                T_base_seat=geometry.make_T(np.eye(3), settings.seat_in_base_m),
                T_body_camera=geometry.make_T(geometry.R_BODY_CAMERA, settings.drone_camera_in_body_m),
                pose_timeout_s=settings.pose_timeout_s,
            ),
        )
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._status = node.publisher(keys.MISSION_STATUS, mission_pb2.MissionStatus, sensor=False)
        self._handover = node.publisher(keys.drone_handover(drone_id), tracker_pb2.Handover, sensor=False)
        self._thread = threading.Thread(target=self._loop, name=f"mission-{drone_id}", daemon=True)
        self.checkpoint_path = paths.run_dir() / f"mission-{drone_id}.json"
        self._written, self._written_t = "", -1.0
        self.step_errors = 0  # steps that raised (a defect: logged with its traceback once)
        self._holding_what = ""  # what the machine waited for at the last step (logged on change)
        self.resumed: str = ""  # the mission id taken over from a checkpoint, "" when none was
        place = settings.wait_place(drone_id)
        self.wait_T: F64 | None = None if place is None else park.waiting_pose(place)
        # where the drone is when not flying: None = on the deck, else where it waits (T_world_body)
        self.rests_at: F64 | None = None if on_deck else self.wait_T
        self.park_state = ""  # "", PARKING, PARKED or PARK_FAILED (the status shows it until the next START)
        self.park_reason = ""
        self._place_rest(self.rests_at)

    # -- wiring -------------------------------------------------------------------------------------
    def start(self) -> None:
        d, P = self.drone_id, self.pipeline
        now = time.monotonic
        sub = self.node.subscribe
        sub(keys.drone_state(d), drone_pb2.DroneState, self._locked(lambda m: P.on_state(m, now())))
        sub(keys.drone_pose(d), tracker_pb2.TrackedPose, self._locked(lambda m: P.on_pose(m, now())))
        self._load_checkpoint()
        self._thread.start()

    # -- where the drone rests: the deck or its waiting place ---------------------------------------
    def _place_rest(self, T_world_body: F64 | None) -> None:
        """The next mission starts from the deck (None) or from the floor at ``T_world_body``: the
        pre-flight's nominal seat and the machine's take-off follow (caller holds the lock or owns it)."""
        self.rests_at = T_world_body
        P = self.pipeline
        P.setup = replace(P.setup, start_T_world_body=T_world_body)
        P.machine.config = replace(P.machine.config, start_on_deck=T_world_body is None)

    @property
    def on_deck(self) -> bool:
        return self.rests_at is None

    @property
    def busy(self) -> bool:
        """Flying a mission or parking."""
        return self.park_state == "PARKING" or self.pipeline.machine.state not in (
            State.IDLE,
            State.LANDED,
            State.FAILED,
            State.ABORTED,
        )

    def _after_landing(self) -> None:
        """A mission that ended LANDED: the drone is on the deck when the ToF saw the deck below on its way
        down (judged without the estimate), where it came down when it saw the floor; without that
        verdict, on the deck when its tracked pose says it came down at the deck's height."""
        P = self.pipeline
        over = P.machine.landed_over
        pose = P.latest.pose
        if over == "deck":
            self._place_rest(None)
            return
        if pose is None or pose.lost or not pose.HasField("T_world_body"):
            return  # no better knowledge: where it was
        T = geometry.pose_to_T(pose.T_world_body)
        deck, _ = P.deck()
        if over != "floor" and float(T[2, 3]) > 0.5 * float(deck[2]):
            self._place_rest(None)
        else:
            self._place_rest(park.resting_pose(T[:3, 3], geometry.yaw_of(T)))

    # -- the checkpoint --------------------------------------------------------------------------------
    def health_counters(self) -> dict[str, float]:
        return {"mission.step_errors": float(self.step_errors), "mission.resumed": float(bool(self.resumed))}

    def _load_checkpoint(self) -> None:
        path = self.checkpoint_path
        try:
            text = path.read_text()
        except FileNotFoundError:
            return
        except OSError as exc:
            log.warning("mission checkpoint %s unreadable (%s): starting without it", path, exc)
            return
        try:
            snap = json.loads(text)
            if not isinstance(snap, dict):
                raise ValueError("not a JSON object")
            if snap.get("rests_at", "deck") != "deck" and not isinstance(snap.get("rests_at"), list):
                raise ValueError("rests_at is neither 'deck' nor a pose")
            age_s = (time.time_ns() - int(snap.get("saved_ns", 0))) * 1e-9
            limit = self.s.resume_within_s
            too_old = f"the mission service was down {age_s:.0f} s (resumes within {limit:g} s): mission over"
            with self._lock:
                self.pipeline.restore(snap, time.monotonic(), too_old=too_old if age_s > limit else "")
                rests = snap.get("rests_at", "deck")
                if rests != "deck":
                    T = np.asarray(rests, dtype=np.float64).reshape(4, 4)
                    if not np.all(np.isfinite(T)):
                        raise ValueError("rests_at is not a finite pose")
                    self._place_rest(T)
                else:
                    self._place_rest(None)
                state = self.pipeline.machine.state
                mission_id = self.pipeline.mission_id
        except (ValueError, TypeError) as exc:
            bad = path.with_suffix(".bad.json")
            os.replace(path, bad)
            log.warning("mission checkpoint %s does not fit (%s): kept as %s, starting without it", path, exc, bad)
            return
        if self.pipeline.resuming:
            self.resumed = mission_id
            log.warning("resuming mission %s in %s (checkpoint %s)", mission_id, state.value, path)
        else:
            log.info("last mission %s ended %s (checkpoint %s)", mission_id or "-", state.value, path)

    def _save_checkpoint(self, snap: dict[str, object]) -> None:
        """Written when it changed, and once a second anyway (its ``saved_ns`` says how fresh it is)."""
        text = json.dumps(snap, separators=(",", ":"))
        now = time.monotonic()
        if text == self._written and now - self._written_t < 1.0:
            return
        try:
            paths.write_atomic(
                self.checkpoint_path, json.dumps({**snap, "saved_ns": time.time_ns()}, separators=(",", ":"))
            )
        except OSError as exc:
            self.node.warn_once("mission checkpoint", f"mission checkpoint {self.checkpoint_path} not written: {exc}")
            return
        self._written, self._written_t = text, now

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=3.0)

    def _locked(self, fn: Callable[[M], None]) -> Callable[[M, str], None]:
        def handler(msg: M, _key: str) -> None:
            with self._lock:
                fn(msg)

        return handler

    def _fetch_video(self) -> str | None:
        """The drone's newest frame from drone_link into the pipeline, as the lock-step harness hands it
        one before a start, the pre-flight and the capture; None, or why there is none."""
        key = keys.drone_video_latest(self.drone_id)
        ask = common_pb2.Header(stamp_ns=time.time_ns())
        try:
            frame = self.node.request(key, ask, drone_pb2.DroneVideoFrame, timeout_s=self.s.video_timeout_s)
        except RequestError as exc:
            reason = f"drone_link: {exc}"
            with self._lock:
                self.pipeline.no_video(reason)
            return reason
        with self._lock:
            self.pipeline.on_video(frame)
        return None

    def command(self, cmd: mission_pb2.MissionCommand) -> mission_pb2.MissionCommandAck:
        """An operator's command for this drone (the fleet has checked the deck)."""
        Kind = mission_pb2.MissionCommand
        if cmd.kind == Kind.KIND_PARK:
            return self._park_request(cmd)
        if cmd.kind == Kind.KIND_START:
            self._fetch_video()  # the start is refused without a frame: the pre-flight needs one
        one = mission_pb2.MissionCommand()
        one.CopyFrom(cmd)
        del one.drone_ids[:]
        one.drone_ids.append(self.drone_id)
        with self._lock:
            if cmd.kind == Kind.KIND_START and self.park_state == "PARKING":
                return self._ack(cmd, False, "the drone is parking")
            ack = self.pipeline.command(one, time.monotonic())
            if ack.accepted and cmd.kind == Kind.KIND_START:
                self.park_state = self.park_reason = ""
        ack.header.stamp_ns = time.time_ns()
        return ack

    def _ack(self, cmd: mission_pb2.MissionCommand, ok: bool, error: str) -> mission_pb2.MissionCommandAck:
        return mission_pb2.MissionCommandAck(
            header=common_pb2.Header(stamp_ns=time.time_ns()),
            request_id=cmd.request_id,
            accepted=ok,
            error=error,
            mission_id=self.pipeline.mission_id,
        )

    # -- PARK: clear the deck ---------------------------------------------------------------------------
    def park_refusal(self) -> str:
        """Why the drone cannot park now ("" when it can)."""
        P = self.pipeline
        if self.busy:
            return f"drone {self.drone_id} is busy ({self.park_state or P.machine.state.value})"
        if not self.on_deck:
            return f"drone {self.drone_id} is not on the deck"
        if self.wait_T is None:
            return f"drone {self.drone_id} has no waiting place (RESIGHT_MISSION_WAIT_PLACES)"
        st = P.latest.state
        if st is None or P.state_silent_s(time.monotonic(), consume=False) >= self.s.state_timeout_s:
            return "drone link silent: no fresh drone state"
        if st.flying:
            return f"drone {self.drone_id} is flying"
        return ""

    def _park_request(self, cmd: mission_pb2.MissionCommand) -> mission_pb2.MissionCommandAck:
        with self._lock:
            why = self.park_refusal()
            if not why:
                self.park_state, self.park_reason = "PARKING", "clearing the deck: to the waiting place"
        if why:
            return self._ack(cmd, False, why)
        self._background("park", self._park)
        self._publish_status()
        return self._ack(cmd, True, "")

    def _fresh_pose(self, timeout_s: float) -> tracker_pb2.TrackedPose | None:
        """The tracker's newest pose of the drone once one newer than now is in (None within ``timeout_s``)."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s and not self._stop.is_set():
            with self._lock:
                L = self.pipeline.latest
                if L.pose is not None and L.pose_t > t0 and not L.pose.lost:
                    return L.pose
            time.sleep(0.05)
        return None

    def _fly(self, cmd: drone_pb2.DroneCommand) -> str:
        """One drone command to drone_link, waited for: "ok" or why not."""
        cmd.drone_id, cmd.request_id = self.drone_id, uuid.uuid4().hex
        cmd.header.stamp_ns = time.time_ns()
        try:
            ack = self.node.request(keys.drone_cmd(self.drone_id), cmd, drone_pb2.DroneCommandAck, timeout_s=40.0)
        except RequestError as exc:
            return f"no answer from drone_link: {exc}"
        if ack.outcome != drone_pb2.DroneCommandAck.OUTCOME_OK:
            return f"outcome {ack.outcome}: {ack.error}"
        return "ok"

    def _park(self) -> None:
        """Take off, fly to the waiting place (one correcting go when the first ends more than
        :data:`park.ARRIVED_M` off), land; the drone then rests there, where the tracker saw it land."""
        Kind = drone_pb2.DroneCommand
        assert self.wait_T is not None
        wait_xy = (float(self.wait_T[0, 3]), float(self.wait_T[1, 3]))
        why = self._fly(Kind(kind=Kind.KIND_TAKEOFF))
        for attempt in range(2):
            if why != "ok":
                break
            pose = self._fresh_pose(3.0)
            if pose is None:
                why = "no tracked pose after the take-off"
                break
            p = geometry.from_vec3(pose.position_m)
            if attempt > 0 and float(np.linalg.norm(p[:2] - np.array(wait_xy))) < park.ARRIVED_M:
                break
            try:
                target = park.go_target(p, pose.yaw_rad, wait_xy, vehicles.DRONE_TAKEOFF_HEIGHT_M)
            except ValueError as exc:
                why = str(exc)
                break
            if attempt > 0:
                target[2] = 0.0  # the correction stays at the height the first go reached
            if not park.can_go(target):
                break  # nearer than the Tello's smallest go: there
            go = Kind(kind=Kind.KIND_GO, speed_mps=0.5)
            go.target_m.x, go.target_m.y, go.target_m.z = (float(v) for v in target)
            why = self._fly(go)
        landed = self._fly(Kind(kind=Kind.KIND_LAND))
        pose = self._fresh_pose(2.0)
        with self._lock:
            if landed == "ok":
                if pose is not None and pose.HasField("T_world_body"):
                    T = geometry.pose_to_T(pose.T_world_body)
                    self._place_rest(park.resting_pose(T[:3, 3], geometry.yaw_of(T)))
                else:
                    self._place_rest(self.wait_T)
            ok = why == "ok" and landed == "ok"
            self.park_state = "PARKED" if ok else "PARK_FAILED"
            self.park_reason = "at the waiting place" if ok else f"park: {why if why != 'ok' else landed}"
        log.info("drone %s: %s (%s)", self.drone_id, self.park_state, self.park_reason)
        self._publish_status()

    # -- acting ---------------------------------------------------------------------------------------
    def _background(self, name: str, fn: Callable[[], None]) -> None:
        threading.Thread(target=fn, name=name, daemon=True).start()

    def _do(self, a: Action) -> None:
        if a.kind == "drone" and a.command is not None:
            cmd = a.command
            self._background("drone-cmd", lambda: self._send(cmd))
        elif a.kind == "preflight":
            self._background("preflight", self._run_preflight)
        elif a.kind == "capture":
            self._background("capture", self._capture)
        elif a.kind == "rover" and a.rover_twist is not None:
            v, w, duration = a.rover_twist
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
        except RequestError as exc:
            log.warning("rover drive: no answer from rover_sensing: %s", exc)
            ack = None
        if ack is None or not ack.accepted:
            with self._lock:
                self.pipeline.drive_failed()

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
            ack = self.node.request(keys.drone_cmd(self.drone_id), cmd, drone_pb2.DroneCommandAck, timeout_s=timeout)
        except RequestError as exc:
            ack = None
            outcome = f"no answer from drone_link: {exc}"
        if cmd.kind == drone_pb2.DroneCommand.KIND_EMERGENCY:
            return
        with self._lock:
            if ack is not None:
                self.pipeline.command_acked(ack)
            else:
                self.pipeline.command_done(outcome)

    def _run_preflight(self) -> None:
        try:
            ans = self.node.request(keys.MAP_QUERY, whole_map_query(), map_pb2.MapAnswer, timeout_s=20.0)
            pmap = map_from_answer(ans)
        except (RequestError, ValueError) as exc:
            with self._lock:
                self.pipeline.preflight_failed(f"no map from the map store: {exc}")
            return
        # the search takes a second or two: on the frame taken now, outside the lock
        self._fetch_video()
        with self._lock:
            inputs = self.pipeline.preflight_inputs()
        if inputs is None:
            return
        res = inputs.run(pmap)
        with self._lock:
            handover = self.pipeline.preflight_done(res, time.monotonic())
        if handover is not None:
            handover.header.stamp_ns = time.time_ns()
            self._handover.put(handover)
            log.info("hand-over %s: %s", handover.handover_id, res.reason)

    def _capture(self) -> None:
        missing = self._fetch_video()
        if missing is not None:
            log.warning("scene capture: no drone video frame: %s", missing)
        with self._lock:
            kf = self.pipeline.capture()
        ok = False
        if kf is not None:
            try:
                ack = self.node.request(keys.MAP_KEYFRAME, kf, map_pb2.KeyframeAck, timeout_s=10.0)
                ok = ack.stored
            except RequestError as exc:
                log.warning("scene capture not stored: %s", exc)
        with self._lock:
            self.pipeline.capture_done(ok)

    # -- the loop -------------------------------------------------------------------------------------
    def status(self) -> mission_pb2.MissionStatus:
        with self._lock:
            return self._status_now()

    def _status_now(self) -> mission_pb2.MissionStatus:
        st = self.pipeline.status(time.time_ns())
        if self.park_state:
            st.state, st.reason = self.park_state, self.park_reason
            st.active, st.landed = self.park_state == "PARKING", False
        return st

    def _publish_status(self) -> None:
        self._status.put(self.status())

    def _loop(self) -> None:
        period = 1.0 / self.s.rate_hz
        next_status = 0.0
        while not self._stop.wait(period):
            with self._lock:
                try:
                    actions, changed = self.pipeline.step(time.monotonic())
                except Exception as exc:  # a fault of ours must not end the loop: the status goes on
                    actions, changed = [], False
                    self.step_errors += 1
                    if self.step_errors == 1:
                        log.exception("mission step failed (counted in mission.step_errors; going on)")
                    else:
                        self.node.warn_once("mission step", f"mission step failed again: {exc!r}")
                if changed and self.follows_place and self.pipeline.machine.state == State.LANDED:
                    self._after_landing()
                status = self._status_now()
                holding = self.pipeline.machine.holding
                rests = "deck" if self.rests_at is None else [float(v) for v in self.rests_at.ravel()]
                snap = {**self.pipeline.snapshot(), "rests_at": rests}
            self._save_checkpoint(snap)
            with self._lock:
                m = self.pipeline.machine
                last = m.history[-1] if changed and m.history else None
            what = holding.split(":", 1)[0]
            if what != self._holding_what:
                if what:
                    log.info("drone %s mission %s: waiting for %s", self.drone_id, self.pipeline.mission_id, holding)
                self._holding_what = what
            for a in actions:
                self._do(a)
            now = time.monotonic()
            if changed or now >= next_status:
                if last is not None:
                    log.info(
                        "drone %s mission %s: %s → %s (%s)",
                        self.drone_id,
                        self.pipeline.mission_id,
                        last.from_state,
                        last.to_state,
                        last.reason,
                    )
                self._status.put(status)
                next_status = now + 1.0 / self.s.status_rate_hz


class MissionService:
    """The mission service: a :class:`DroneMission` per drone, ``mission/cmd`` for all of them, the deck
    shared (one drone on it at a time, one drone flying at a time)."""

    def __init__(self, node: Node, settings: MissionSettings) -> None:
        self.node, self.s = node, settings
        first = settings.first_on_deck()
        self.missions = {d: DroneMission(node, settings, d, on_deck=d == first) for d in settings.fleet()}

    @property
    def first(self) -> DroneMission:
        return next(iter(self.missions.values()))

    # the single drone's view (a service of one drone, as before several)
    @property
    def pipeline(self) -> MissionPipeline:
        return self.first.pipeline

    @property
    def checkpoint_path(self) -> Path:
        return self.first.checkpoint_path

    @property
    def _lock(self) -> threading.Lock:
        return self.first._lock

    def __getattr__(self, name: str) -> Any:
        """Anything else of a service of one drone is that drone's mission's (its steps, as tests call them)."""
        if name == "missions":
            raise AttributeError(name)
        return getattr(self.first, name)

    @property
    def resumed(self) -> str:
        return self.first.resumed

    def status(self, drone_id: str | None = None) -> mission_pb2.MissionStatus:
        return (self.missions[drone_id] if drone_id is not None else self.first).status()

    def health_counters(self) -> dict[str, float]:
        return {
            "mission.step_errors": float(sum(m.step_errors for m in self.missions.values())),
            "mission.resumed": float(any(m.resumed for m in self.missions.values())),
            "mission.drones": float(len(self.missions)),
        }

    def start(self) -> None:
        r = self.s.rover_id
        now = time.monotonic
        sub = self.node.subscribe
        for m in self.missions.values():
            m.start()
        sub(keys.rover_pose(r), rover_pb2.RoverPose, self._each(lambda P, msg: P.on_rover(msg)))
        sub(keys.rover_detection(r), tracker_pb2.DroneDetection, self._each(lambda P, msg: P.on_detection(msg, now())))
        sub(keys.MAP_STATS, map_pb2.MapStats, self._each(lambda P, msg: P.on_stats(msg)))
        self.node.queryable(keys.MISSION_CMD, mission_pb2.MissionCommand, self._on_command)

    def close(self) -> None:
        for m in self.missions.values():
            m.close()

    def _each(self, fn: Callable[[MissionPipeline, M], None]) -> Callable[[M, str], None]:
        """A shared input (the rover, its detections, the map's size) handed to every drone's pipeline."""

        def handler(msg: M, _key: str) -> None:
            first_error: ValueError | None = None
            for m in self.missions.values():
                with m._lock:
                    try:
                        fn(m.pipeline, msg)
                    except ValueError as exc:  # refused by name: the same for every drone, raised once
                        first_error = first_error or exc
            if first_error is not None:
                raise first_error

        return handler

    def deck_holder(self) -> str:
        """The drone on the deck ("" when none is)."""
        return next((d for d, m in self.missions.items() if m.on_deck), "")

    def _refusal(self, cmd: mission_pb2.MissionCommand, ids: list[str]) -> str:
        Kind = mission_pb2.MissionCommand
        if cmd.kind not in (Kind.KIND_START, Kind.KIND_PARK):
            return ""
        if len(ids) != 1:
            return f"{kind_name(cmd.kind)} names one drone (drone_ids), of {list(self.missions)}"
        d = ids[0]
        other = next((o for o, m in self.missions.items() if o != d and m.busy), None)
        if other is not None:
            return f"drone {other} is flying: one drone at a time on the rover"
        holder = self.deck_holder()
        if cmd.kind == Kind.KIND_START and holder not in ("", d):
            return f"the deck is taken by drone {holder}: PARK it first"
        return ""

    def _on_command(self, cmd: mission_pb2.MissionCommand, _k: str) -> mission_pb2.MissionCommandAck:
        """ValueError names a drone this service does not fly (an error reply, as any refused request)."""
        Kind = mission_pb2.MissionCommand
        one_only = cmd.kind in (Kind.KIND_START, Kind.KIND_PARK)
        ids = list(cmd.drone_ids) or ([self.first.drone_id] if len(self.missions) == 1 or not one_only else [])
        unknown = [d for d in ids if d not in self.missions]
        if unknown:
            raise ValueError(f"unknown drone id(s) {unknown}: this mission flies drones {list(self.missions)}")
        why = self._refusal(cmd, ids)
        if why:
            ack = self.first._ack(cmd, False, why)
        else:
            acks = [self.missions[d].command(cmd) for d in ids]
            ack = next((a for a in acks if a.accepted), acks[0])  # an abort for every drone: one took it
            if len(acks) > 1:
                ack.error = "; ".join(f"drone {d}: {a.error}" for d, a in zip(ids, acks, strict=True) if a.error)
        log.info(
            "operator %r: %s for drone(s) %s → %s",
            cmd.operator or "?",
            kind_name(cmd.kind),
            ",".join(ids),
            "accepted" if ack.accepted else f"refused: {ack.error}",
        )
        return ack
