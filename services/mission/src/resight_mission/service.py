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
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import numpy as np
from resight import geometry, paths
from resight.bus import keys
from resight.bus.node import Node, RequestError
from resight.render.wire import map_from_answer, whole_map_query
from resight.v1 import common_pb2, drone_pb2, map_pb2, mission_pb2, rover_pb2, tracker_pb2

from resight_mission.machine import Action, mission_config
from resight_mission.pipeline import MissionPipeline, MissionSetup
from resight_mission.settings import MissionSettings

log = logging.getLogger(__name__)

M = TypeVar("M")


def kind_name(kind: int) -> str:
    """A mission command kind's name, or its number when it is none of ours (``Kind.Name`` raises on those:
    the refusal's acknowledgement became an error reply)."""
    Kind = mission_pb2.MissionCommand.Kind
    return Kind.Name(kind) if kind in Kind.values() else f"kind {kind}"  # type: ignore[arg-type]


class MissionService:
    def __init__(self, node: Node, settings: MissionSettings) -> None:
        self.node, self.s = node, settings
        self.pipeline = MissionPipeline(
            mission_config(
                settings.profile, rover_drive_m=settings.rover_drive_m, link_silence_s=settings.state_timeout_s
            ),
            MissionSetup(
                drone_id=settings.drone_id,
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
        self._handover = node.publisher(keys.drone_handover(settings.drone_id), tracker_pb2.Handover, sensor=False)
        self._thread = threading.Thread(target=self._loop, name="mission", daemon=True)
        self.checkpoint_path = paths.run_dir() / f"mission-{settings.drone_id}.json"
        self._written, self._written_t = "", -1.0
        self.step_errors = 0  # steps that raised (a defect: logged with its traceback once)
        self.resumed: str = ""  # the mission id taken over from a checkpoint, "" when none was

    # -- wiring -------------------------------------------------------------------------------------
    def start(self) -> None:
        d, r, P = self.s.drone_id, self.s.rover_id, self.pipeline
        now = time.monotonic
        sub = self.node.subscribe
        sub(keys.drone_state(d), drone_pb2.DroneState, self._locked(lambda m: P.on_state(m, now())))
        sub(keys.drone_pose(d), tracker_pb2.TrackedPose, self._locked(lambda m: P.on_pose(m, now())))
        sub(keys.rover_pose(r), rover_pb2.RoverPose, self._locked(P.on_rover))
        sub(keys.rover_detection(r), tracker_pb2.DroneDetection, self._locked(lambda m: P.on_detection(m, now())))
        sub(keys.MAP_STATS, map_pb2.MapStats, self._locked(P.on_stats))
        self.node.queryable(keys.MISSION_CMD, mission_pb2.MissionCommand, self._on_command)
        self._load_checkpoint()
        self._thread.start()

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
            age_s = (time.time_ns() - int(snap.get("saved_ns", 0))) * 1e-9
            limit = self.s.resume_within_s
            too_old = f"the mission service was down {age_s:.0f} s (resumes within {limit:g} s): mission over"
            with self._lock:
                self.pipeline.restore(snap, time.monotonic(), too_old=too_old if age_s > limit else "")
                state = self.pipeline.machine.state
                mission_id = self.pipeline.mission_id
        except ValueError as exc:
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
        tmp: Path = self.checkpoint_path.with_suffix(".tmp")
        try:
            tmp.write_text(json.dumps({**snap, "saved_ns": time.time_ns()}, separators=(",", ":")))
            os.replace(tmp, self.checkpoint_path)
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
        key = keys.drone_video_latest(self.s.drone_id)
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

    def _on_command(self, cmd: mission_pb2.MissionCommand, _k: str) -> mission_pb2.MissionCommandAck:
        if cmd.kind == mission_pb2.MissionCommand.KIND_START:
            self._fetch_video()  # the start is refused without a frame: the pre-flight needs one
        with self._lock:
            ack = self.pipeline.command(cmd, time.monotonic())
        ack.header.stamp_ns = time.time_ns()
        log.info(
            "operator %r: %s → %s",
            cmd.operator or "?",
            kind_name(cmd.kind),
            "accepted" if ack.accepted else f"refused: {ack.error}",
        )
        return ack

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
            ack = self.node.request(keys.drone_cmd(self.s.drone_id), cmd, drone_pb2.DroneCommandAck, timeout_s=timeout)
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
            return self.pipeline.status(time.time_ns())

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
                status = self.pipeline.status(time.time_ns())
                snap = self.pipeline.snapshot()
            self._save_checkpoint(snap)
            with self._lock:
                m = self.pipeline.machine
                last = m.history[-1] if changed and m.history else None
            for a in actions:
                self._do(a)
            now = time.monotonic()
            if changed or now >= next_status:
                if last is not None:
                    log.info(
                        "mission %s: %s → %s (%s)",
                        self.pipeline.mission_id,
                        last.from_state,
                        last.to_state,
                        last.reason,
                    )
                self._status.put(status)
                next_status = now + 1.0 / self.s.status_rate_hz
