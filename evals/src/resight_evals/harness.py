"""The whole mission in lock-step with the simulator, driving the services' own pipelines.

This module composes nothing of its own: it feeds each service's pipeline the messages the live
stack would carry and hands the pipeline's outputs to the next one, one simulated step at a time.

Per step of ``dt_s`` simulated seconds: the mission pipeline decides (:class:`MissionPipeline`); its
drone commands go through drone_link's planner and outcome (:mod:`resight_drone_link.pipeline`) to the
simulated Tello as SDK text; the simulator advances; the drone's state and camera frame become
``DroneState`` / ``DroneVideoFrame`` messages for the tracker pipeline (:class:`TrackerPipeline`) and
the mission; every ``rover_every`` steps the rover's RGB-D frame becomes an ``RgbdFrame`` for the
tracker's detector (eq. 5). The tracker's renders of the map are answered by the renderer library on
the map store's map (:class:`MapBuilder`, what the renderer service holds) ``render_latency_s``
later, as the renderer service answers the live tracker. Truth is read only to score the run
(landing error, trajectory error), never by the estimators.
"""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt
from resight import geometry, vehicles
from resight.render import PointMap, View, render
from resight.v1 import common_pb2, drone_pb2, mission_pb2, rover_pb2, tracker_pb2
from resight_drone_link import pipeline, safety, tello_text
from resight_drone_link.settings import DroneLinkSettings
from resight_map_store.db import KeyframeDb
from resight_map_store.mapping import MapBuilder
from resight_map_store.pipeline import MapStorePipeline
from resight_mission.machine import Action, MissionConfig, State, mission_config
from resight_mission.pipeline import MissionPipeline, MissionSetup
from resight_mission.preflight import PreflightResult
from resight_rover_sensing.base import BaseFeedback
from resight_rover_sensing.pipeline import FrameOut, RoverSensingPipeline, RoverSetup
from resight_rover_sensing.tum import RgbdSample
from resight_sim.lockstep import SimConfig, Simulation
from resight_tracker.pipeline import Outputs, RenderAsk, TrackerConfig, TrackerPipeline
from resight_tracker.vo import RenderedView

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]
Kind = drone_pb2.DroneCommand.Kind
MC = mission_pb2.MissionCommand.Kind


@dataclass
class RunConfig:
    seed: int = 0
    profile: str = "short"
    dt_s: float = 1.0 / 15.0
    rover_every: int = 3  # rover RGB-D frames at dt·3 (5 Hz)
    drone_image_scale: float = 0.5  # the VO works at half resolution; render the truth there
    max_sim_s: float = 240.0  # one mission, START to its end (simulated s)
    map_frames: int = 3
    # The drone is put on its seat by hand (paper IV.A): seeded placement error, σ per axis / yaw.
    seat_sigma_m: float = 0.012
    seat_sigma_rad: float = math.radians(1.5)
    # failsafe injection (tests): (sim time, what)
    inject: tuple[tuple[float, str], ...] = ()
    mission: MissionConfig | None = None
    # the renderer service's answer comes this much later (the live round trip, about)
    render_latency_s: float = 0.05


@dataclass
class Sample:
    t_s: float
    state: str
    est_m: F64
    truth_m: F64
    rover_used: bool
    vo_used: bool


@dataclass
class RunResult:
    seed: int
    landed: bool
    landing_error_m: float  # horizontal, drone centre to deck centre; guard → 0.15
    on_guard: bool
    missed: bool
    landing_offset_m: tuple[float, float]  # in the deck frame (x forward, y left)
    states: list[dict[str, object]]
    duration_s: float
    wall_s: float
    preflight: PreflightResult | None
    samples: list[Sample] = field(default_factory=list)
    scene_rgb: U8 | None = None
    scene_render_rgb: U8 | None = None
    refused: str = ""
    seat_error_m: float = float("nan")


def T_body_camera() -> F64:
    return vehicles.T_body_camera()


def landing_score(sim: Simulation, drone_id: str) -> tuple[float, bool, bool, tuple[float, float]]:
    """(error_m, on_guard, missed, offset) of a drone at rest, from the simulator's truth
    (:func:`resight.vehicles.deck_landing`, the paper's rule: a guard counts 0.15 m)."""
    T_deck = sim.rover.T_world_base @ vehicles.T_base_deck()
    s = vehicles.deck_landing(T_deck, sim.drone(drone_id).T_world_body[:3, 3])
    return s.error_m, s.on_guard, not s.on_deck, s.offset_m


def ns(t_s: float) -> int:
    """A simulated time as a message stamp."""
    return int(round(t_s * 1e9))


class RoverSide:
    """The rover's services in lock-step: rover_sensing's pipeline on the simulated base's odometers
    and camera, its keyframes into the map store's pipeline (a SQLite log in a temporary folder, as
    the service keeps it), relocalization rendering the map store's map (what the renderer service
    holds). Shared by the drones that take turns on the rover."""

    def __init__(self, sim: Simulation, setup: RoverSetup | None = None, voxel_m: float = 0.01) -> None:
        self.sim = sim
        self.sensing = RoverSensingPipeline(setup or RoverSetup(rover_id=sim.rover.rover_id))
        self._dir = tempfile.TemporaryDirectory(prefix="resight-lockstep-")
        self.store = MapStorePipeline(KeyframeDb(Path(self._dir.name) / "map.sqlite"), MapBuilder(voxel_m=voxel_m))
        self.pose: rover_pb2.RoverPose | None = None

    @property
    def pmap(self) -> PointMap:
        return self.store.builder.map

    def feedback(self) -> rover_pb2.RoverPose:
        """The base's feedback (its encoders' odometers) through rover_sensing: the rover's pose."""
        r = self.sim.rover
        fb = BaseFeedback(
            ns(self.sim.t_s), r.v_left, r.v_right, r.odometer_left_m, r.odometer_right_m, 0.0, 0.0, r.yaw, r.battery_v
        )
        _odom, self.pose = self.sensing.on_feedback(fb)
        return self.pose

    def _render(self, T: F64) -> View:
        intr = self.sim.rover_intrinsics
        return render(self.pmap, T, intr)

    def frame(self) -> FrameOut:
        """The rover camera's frame through rover_sensing (stamped with its estimate); a keyframe is
        relocalized against the map store's map, stored, and its correction applied."""
        rgb, depth, _ = self.sim.rover_rgbd()
        raw = np.clip(np.round(depth * 1000.0), 0, 65535).astype(np.uint16)
        sample = RgbdSample(self.sim.t_s, rgb, raw.astype(np.float32) / 1000.0, raw, 1000.0, self.sim.rover_intrinsics)
        stamp = ns(self.sim.t_s)
        out = self.sensing.frame(sample, stamp)
        if out.frame.is_keyframe:
            self.sensing.keyframe(sample, stamp, self._render, out)
            if out.correction is not None and self.store.correction(out.correction):
                self.store.rebuild()
            if out.pose is not None:
                self.pose = out.pose
            if out.keyframe is not None:
                ack, decoded = self.store.keyframe(out.keyframe)
                if decoded is not None:
                    self.store.add(decoded)
                if ack.stored:
                    self.sensing.keyframe_stored(out.keyframe)
        return out


class LockstepMission:
    """One seeded mission run: build the rover's map, pre-flight, fly the pipelines, score."""

    def __init__(
        self,
        cfg: RunConfig,
        sim: Simulation | None = None,
        drone_id: str = "0",
        rover: RoverSide | None = None,
        start_T_world_body: F64 | None = None,
    ) -> None:
        """One drone's mission. ``sim`` and ``rover`` are shared when several drones take turns on
        the same rover; ``start_T_world_body`` is where the drone is known to wait when it does not
        start on the deck (the pre-flight search starts from there)."""
        self.cfg = cfg
        own = sim is None
        self.sim = sim if sim is not None else Simulation(SimConfig(seed=cfg.seed, drones=1))
        self.drone_id = drone_id
        self.start_T_world_body = start_T_world_body
        if own:
            self._place_by_hand()
        self.rover = rover if rover is not None else RoverSide(self.sim)
        self.T_bc = T_body_camera()
        # what drone_link says the camera is (RESIGHT_DRONE_LINK_CAMERA_FILE: a calibration, by default the
        # published Tello one), not what the simulator's lens is (RESIGHT_SIM_CAMERA_LENS / _FILE)
        full = DroneLinkSettings().camera_intrinsics()
        self.drone_intr = full
        self.vo_intr = geometry.scaled_intrinsics(full, cfg.drone_image_scale)
        self.tracker = TrackerPipeline(
            TrackerConfig(drone_ids=(drone_id,), rover_id=self.sim.rover.rover_id, seed=cfg.seed)
        )
        self.mission = MissionPipeline(
            cfg.mission or mission_config(cfg.profile),
            MissionSetup(drone_id=drone_id, rover_id=self.sim.rover.rover_id, start_T_world_body=start_T_world_body),
        )
        self.machine = self.mission.machine
        self.limits = DroneLinkSettings().limits()  # drone_link's own limits, as the live service reads them
        self.flying = False  # drone_link's belief
        self._pending: tuple[drone_pb2.DroneCommand, safety.Plan] | None = None  # SDK text in flight
        self._hover_until: tuple[drone_pb2.DroneCommand, float] | None = None
        self._renders: list[tuple[float, RenderAsk]] = []  # (due sim s, ask)
        self._pose: tracker_pb2.TrackedPose | None = None  # the tracker's latest, as drone_link reads it
        self._link_ok = True
        self._video_seq = 0
        self.samples: list[Sample] = []
        self.scene_rgb: U8 | None = None
        self.scene_render_rgb: U8 | None = None
        self.seat_error_m = float("nan")
        self._rover_twist: tuple[float, float, float] | None = None  # (v, ω, until sim s)
        self._blind_until = -math.inf  # failsafe injection: the drone's camera sees nothing
        self._t0 = 0.0  # simulated time the current mission started at

    def _place_by_hand(self) -> None:
        """Scenario set-up: a person seats the drone near, not exactly at, its nominal seat (the
        simulator's own placement, which its reset over the bus uses too)."""
        c = self.cfg
        self.sim.seat_by_hand(self.drone_id, c.seed, c.seat_sigma_m, c.seat_sigma_rad, c.dt_s)

    # -- the rover's side ------------------------------------------------------------------------
    def build_map(self) -> None:
        """The rover looks before the mission: ``map_frames`` frames through rover_sensing (the
        first is a keyframe: the map store's map)."""
        for _ in range(self.cfg.map_frames if len(self.pmap) == 0 else 0):
            self.rover.feedback()
            self.rover.frame()
            self.sim.step(self.cfg.dt_s)
        self.mission.on_stats(self.rover.store.builder.stats())
        self.mission.on_rover(self.rover.feedback())

    @property
    def mapper(self) -> MapBuilder:
        return self.rover.store.builder

    @property
    def pmap(self) -> PointMap:
        return self.rover.pmap

    def nominal_seat(self) -> F64:
        """Where the drone is expected to be before take-off (the mission pipeline's nominal seat)."""
        self.mission.on_rover(self.rover.feedback())
        return self.mission.nominal_seat()

    # -- the drone's side --------------------------------------------------------------------------
    def drone_frame(self, intr: common_pb2.CameraIntrinsics) -> U8:
        if self.sim.t_s < self._blind_until:
            return np.zeros((intr.height, intr.width, 3), np.uint8)
        # the simulator's camera path (its lens and sensor, as the live video frames), at the asked size
        return self.sim.drone_image(self.drone_id, scale=intr.width / self.sim.drone_camera_model.width)

    def video_msg(self, full: bool = False) -> drone_pb2.DroneVideoFrame:
        """The drone camera's frame as drone_link publishes it (rgb8: the lock-step skips the codec);
        at the VO's working resolution, or full size for the pre-flight and the scene."""
        intr = self.drone_intr if full else self.vo_intr
        self._video_seq += 1
        return pipeline.video_message(
            self.drone_id, self._video_seq, self.drone_frame(intr), intr, stamp_ns=ns(self.sim.t_s), encoding="rgb8"
        )

    def state_msg(self) -> drone_pb2.DroneState:
        """The drone's telemetry as drone_link publishes it (the Tello state string in SI units)."""
        sample = tello_text.parse_state(self.sim.drone_state_string(self.drone_id).encode("ascii"))
        return pipeline.state_message(
            self.drone_id, sample, flying=self.flying, stale=not self._link_ok, stamp_ns=ns(self.sim.t_s)
        )

    def _context(self) -> safety.Context:
        st = self.state_msg()
        p = self._pose
        pos = None if p is None or p.lost else (p.position_m.x, p.position_m.y, p.position_m.z)
        return safety.Context(
            flying=self.flying,
            battery_pct=None if st.stale else st.battery_pct,
            state_stale=st.stale,
            position_m=pos,
            yaw_rad=p.yaw_rad if p is not None else None,
            pose_age_s=0.0 if p is not None else math.inf,
        )

    def _ack(self, cmd: drone_pb2.DroneCommand, outcome: int, error: str, sent: str) -> None:
        """drone_link's acknowledgement: to the mission (the command's outcome) and the tracker."""
        ack = pipeline.ack_message(self.drone_id, cmd, outcome, stamp_ns=ns(self.sim.t_s), error=error, sent=sent)
        self.tracker.on_ack(self.drone_id, ack)
        self.mission.command_acked(ack)

    def send(self, cmd: drone_pb2.DroneCommand) -> None:
        """drone_link's command path: plan (safety limits), tell the tracker what is sent, send."""
        Outcome = drone_pb2.DroneCommandAck.Outcome
        if cmd.kind == drone_pb2.DroneCommand.KIND_EMERGENCY:
            self.sim.drone_send(self.drone_id, "emergency")
            self.flying = False
            self._pending = self._hover_until = None
            return
        try:
            plan = safety.plan(cmd, self._context(), self.limits)
        except safety.Rejected as exc:
            self._ack(cmd, Outcome.OUTCOME_REJECTED, str(exc), "")
            return
        if plan.text is None:  # hover: drone_link holds it and answers when it is over
            self._hover_until = (cmd, self.sim.t_s + max(plan.hover_s, self.cfg.dt_s))
            return
        sent = drone_pb2.DroneCommand()
        sent.CopyFrom(cmd)
        sent.header.stamp_ns = ns(self.sim.t_s)
        self.tracker.on_cmd_sent(self.drone_id, sent)
        reply = self.sim.drone_send(self.drone_id, plan.text)
        if reply is not None or not plan.expect_reply:
            self._finish(cmd, plan, reply if reply is not None else "ok")
            return
        self._pending = (cmd, plan)

    def _finish(self, cmd: drone_pb2.DroneCommand, plan: safety.Plan, reply: str) -> None:
        outcome, error, self.flying = pipeline.outcome_of(plan, "ok" if reply == "ok" else "error", reply, self.flying)
        self._ack(cmd, outcome, error, plan.text or "")

    def _poll(self) -> None:
        if self._pending is not None:
            r = self.sim.drone_reply(self.drone_id)
            if r is not None:
                (cmd, plan), self._pending = self._pending, None
                self._finish(cmd, plan, r)
        if self._hover_until is not None and self.sim.t_s >= self._hover_until[1]:
            cmd, self._hover_until = self._hover_until[0], None
            self._ack(cmd, drone_pb2.DroneCommandAck.OUTCOME_OK, "", "")

    def fly(self, cmd: drone_pb2.DroneCommand, timeout_s: float = 60.0) -> str:
        """Fly one command outside the mission machine (e.g. clearing the deck), tracking meanwhile."""
        self.mission.command_sent()
        self.send(cmd)
        t_end = self.sim.t_s + timeout_s
        step = 0
        while self.sim.t_s < t_end:
            out = self.mission.observe(self.sim.t_s)
            if out.last_outcome is not None:
                for _ in range(int(1.0 / self.cfg.dt_s)):  # settle, as the machine does
                    self.sim.step(self.cfg.dt_s)
                    step += 1
                    self._track(step)
                return out.last_outcome
            self.sim.step(self.cfg.dt_s)
            step += 1
            self._poll()
            self._track(step)
        return "timeout"

    def park(self, x_m: float, y_m: float) -> bool:
        """Clear the deck for the next drone: take off, fly to (x, y) on the floor, land there."""
        mk = drone_pb2.DroneCommand
        if self.fly(mk(drone_id=self.drone_id, request_id="park-1", kind=Kind.KIND_TAKEOFF)) != "ok":
            return False
        p = self._pose
        if p is None:
            return False
        d = np.array([x_m, y_m, 0.8]) - geometry.from_vec3(p.position_m)
        c, s = math.cos(p.yaw_rad), math.sin(p.yaw_rad)
        body = (c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2])
        go = mk(drone_id=self.drone_id, request_id="park-2", kind=Kind.KIND_GO, speed_mps=0.5)
        go.target_m.x, go.target_m.y, go.target_m.z = body
        self.fly(go)
        return self.fly(mk(drone_id=self.drone_id, request_id="park-3", kind=Kind.KIND_LAND)) == "ok"

    # -- the services' other outputs ----------------------------------------------------------------
    def _emit(self, out: Outputs) -> None:
        for pose in out.poses:
            self._pose = pose
            self.mission.on_pose(pose, self.sim.t_s)
        for det in out.detections:
            self.mission.on_detection(det, self.sim.t_s)
        for ask in out.renders:
            self._renders.append((self.sim.t_s + self.cfg.render_latency_s, ask))

    def _answer_renders(self) -> None:
        """The renderer service's answers that are due: the map store's map rendered at the pose."""
        due = [r for r in self._renders if r[0] <= self.sim.t_s + 1e-9]
        self._renders = [r for r in self._renders if r[0] > self.sim.t_s + 1e-9]
        for _t, ask in due:
            view: RenderedView | None = None
            if len(self.pmap):
                v = render(self.pmap, ask.T_world_camera, ask.intrinsics, want={"color", "depth"})
                view = RenderedView(v.color, v.depth_m, ask.T_world_camera)
            try:
                self._emit(self.tracker.on_render(ask, view))
            except ValueError:  # a stale answer: the live service drops it with a warning too
                pass

    def do_preflight(self) -> PreflightResult | None:
        self.mission.on_rover(self.rover.feedback())
        self.mission.on_video(self.video_msg(full=True))
        handover = self.mission.preflight(self.pmap, self.sim.t_s)
        res = self.mission.last_preflight
        if res is not None:  # scoring only: how far the recovered seat is from where the drone sits
            truth = self.sim.drone(self.drone_id).T_world_body[:3, 3]
            self.seat_error_m = float(np.linalg.norm(res.T_world_body[:3, 3] - truth))
        if handover is not None:
            handover.header.stamp_ns = ns(self.sim.t_s)
            self._emit(self.tracker.on_handover(handover))
        return res

    def capture(self) -> None:
        """Paper Fig. 14: the mission's scene keyframe (its latest full frame at the fused pose) into
        the map store's builder."""
        self.mission.on_video(self.video_msg(full=True))
        kf = self.mission.capture()
        stored = False
        if kf is not None:
            ack, d = self.rover.store.keyframe(kf)
            stored = ack.stored
            if d is not None:
                self.rover.store.add(d)
                self.scene_rgb = d.rgb
                self.scene_render_rgb = render(self.pmap, d.T_world_camera, d.intr).color
        self.mission.capture_done(stored)

    # -- the loop ----------------------------------------------------------------------------------
    def _apply(self, actions: list[Action]) -> None:
        for a in actions:
            if a.kind == "preflight":
                self.do_preflight()
            elif a.kind == "capture":
                self.capture()
            elif a.kind == "rover" and a.rover_twist is not None:
                v, w, duration = a.rover_twist
                self._rover_twist = (v, w, self.sim.t_s + duration)
            elif a.kind == "drone" and a.command is not None:
                self.send(a.command)

    def _inject(self, t: float) -> None:
        for when, what in self.cfg.inject:
            if abs(t - when) < self.cfg.dt_s / 2:
                track = self.tracker.drone(self.drone_id).tracker
                if what == "link_silent":
                    self._link_ok = False
                elif what == "lose_tracking" and track is not None and track.filter is not None:
                    # the camera is blinded for 2 s (a hand over the lens, a dark doorway): nothing to
                    # track, and the estimate's uncertainty blown up as after a long blind stretch
                    self._blind_until = t + 2.0
                    track.filter.kf.P[:3, :3] = np.eye(3) * 4.0
                elif what == "battery_low":
                    self.sim.drone(self.drone_id).battery_pct = 20.0
                elif what.startswith("operator_"):
                    kind = {
                        "operator_hover": MC.KIND_ABORT_HOVER,
                        "operator_land": MC.KIND_ABORT_LAND,
                        "operator_emergency": MC.KIND_EMERGENCY,
                    }[what]
                    self.mission.command(mission_pb2.MissionCommand(kind=kind), self.sim.t_s)

    def _track(self, step: int) -> None:
        st = self.state_msg()
        self.mission.on_state(st, self.sim.t_s)
        self.tracker.on_state(self.drone_id, st)
        self._answer_renders()
        video = self.video_msg()
        # the live mission asks drone_link for a frame when it needs one; here every frame is at hand
        self.mission.on_video(video)
        self._emit(self.tracker.on_video(self.drone_id, video))
        self.mission.on_rover(self.rover.feedback())
        if step % self.cfg.rover_every == 0:
            self._emit(self.tracker.on_rgbd(self.rover.frame().frame))
            self.mission.on_stats(self.rover.store.builder.stats())
        p = self._pose
        if p is not None and self.tracker.drone(self.drone_id).tracker is not None:
            d = self.sim.drone(self.drone_id)
            self.samples.append(
                Sample(
                    self.sim.t_s,
                    self.machine.state.value,
                    geometry.from_vec3(p.position_m),
                    d.T_world_body[:3, 3].copy(),
                    p.rover_used,
                    p.vo_used,
                )
            )

    def _drive_rover(self) -> None:
        """The rover's base carries out the drive (the UGV's speed command, renewed every step)."""
        if self._rover_twist is None:
            return
        v, w, until = self._rover_twist
        if self.sim.t_s < until:
            self.sim.rover.set_twist(v, w)
            return
        self.sim.rover.set_twist(0.0, 0.0)
        if abs(self.sim.rover.velocity_mps) < 1e-3 and abs(self.sim.rover.yaw_rate_radps) < 1e-3:
            self._rover_twist = None

    def run(self, on_step: Callable[[LockstepMission], None] | None = None) -> RunResult:
        """One mission from where the drone is now: the first from the seat it was put on, each further
        call (missions back to back, no reset) from where the last one landed it, on the same map."""
        wall0 = time.perf_counter()
        self.samples, self.seat_error_m = [], float("nan")
        self._t0 = self.sim.t_s
        self.build_map()
        self._track(0)  # the drone's first state and frame
        ack = self.mission.command(
            mission_pb2.MissionCommand(kind=MC.KIND_START, drone_ids=[self.drone_id]), self.sim.t_s
        )
        if not ack.accepted:
            return self._result(wall0, refused=ack.error)
        step, t_end = 0, self.sim.t_s + self.cfg.max_sim_s
        # step 0 always runs: after an earlier mission the machine leaves LANDED on its first step
        while step == 0 or (
            self.machine.state not in (State.LANDED, State.FAILED, State.ABORTED) and self.sim.t_s < t_end
        ):
            actions, _changed = self.mission.step(self.sim.t_s)
            self._apply(actions)
            self._drive_rover()
            self.sim.step(self.cfg.dt_s)
            step += 1
            self._inject(self.sim.t_s)
            self._poll()
            self._track(step)
            if on_step is not None:
                on_step(self)
            if self.machine.state == State.HOVERING and self.sim.t_s > t_end - 1:
                break
        # let the drone come to rest before scoring
        for _ in range(int(1.0 / self.cfg.dt_s)):
            self.sim.step(self.cfg.dt_s)
        return self._result(wall0)

    @property
    def detector_rebases(self) -> int:
        det = self.tracker.detector
        return det.rebases if det is not None else 0

    def _result(self, wall0: float, refused: str = "") -> RunResult:
        d = self.sim.drone(self.drone_id)
        landed = self.machine.state == State.LANDED and not d.flying
        err, guard, missed, off = landing_score(self.sim, self.drone_id) if landed else (math.nan, False, True, (0, 0))
        states: list[dict[str, object]] = [
            {"t_s": round(t.t_s, 2), "from": t.from_state.value, "to": t.to_state.value, "reason": t.reason}
            for t in self.machine.history
        ]
        return RunResult(
            self.cfg.seed,
            landed and not missed,
            err,
            guard,
            missed,
            off,
            states,
            self.sim.t_s - self._t0,
            time.perf_counter() - wall0,
            self.mission.last_preflight,
            self.samples,
            self.scene_rgb,
            self.scene_render_rgb,
            refused,
            self.seat_error_m,
        )


def run_mission(cfg: RunConfig) -> RunResult:
    return LockstepMission(cfg).run()


# Where the second drone waits (someone put it on the floor beside the rover, facing the same way).
WAIT_SPOT = vehicles.WAIT_PLACES_M[1][1]  # drone "1"'s waiting place (the simulator puts it there)
PARK_SPOT = (-0.7, 0.8)


def run_two_drones(seed: int, profile: str = "short", dt_s: float = 1.0 / 15.0) -> dict[str, object]:
    """The paper's future work: two drones take turns on one rover (lock-step, seeded).

    Drone 0 flies its mission from the deck and lands on it, then clears the deck (parks on the
    floor). Drone 1, waiting on the floor beside the rover, takes off, flies to the deck and lands
    on it, then flies its own mission from the deck and lands back on it. Both take off from and
    land back on the same rover, one after the other; each landing is scored from the truth.
    """
    sim = Simulation(SimConfig(seed=seed, drones=2))
    rng = np.random.default_rng([seed, 77])
    wx, wy, wyaw = WAIT_SPOT
    T_wait_nominal = geometry.body_pose(wx, wy, vehicles.DRONE_HALF_H_M, wyaw)
    dx, dy = rng.normal(0.0, 0.015, 2)
    sim.drone("1").place(wx + dx, wy + dy, 0.0, wyaw + float(rng.normal(0.0, math.radians(2.0))))
    cfg = RunConfig(seed=seed, profile=profile, dt_s=dt_s)
    m0 = LockstepMission(cfg, sim, "0")
    m0._place_by_hand()
    r0 = m0.run()
    parked = bool(r0.landed) and m0.park(*PARK_SPOT)
    to_deck = RunConfig(seed=seed, profile="none", dt_s=dt_s, mission=mission_config("none", start_on_deck=False))
    r1a = (
        LockstepMission(to_deck, sim, "1", rover=m0.rover, start_T_world_body=T_wait_nominal).run() if parked else None
    )
    r1b = LockstepMission(cfg, sim, "1", rover=m0.rover).run() if r1a is not None and r1a.landed else None

    def summary(r: RunResult | None) -> dict[str, object] | None:
        if r is None:
            return None
        return {
            "landed": bool(r.landed),
            "landing_error_m": None if math.isnan(r.landing_error_m) else r.landing_error_m,
            "on_guard": bool(r.on_guard),
            "final_state": r.states[-1]["to"] if r.states else "IDLE",
            "refused": r.refused,
            "sim_s": r.duration_s,
        }

    errs = [r.landing_error_m for r in (r0, r1b) if r is not None and r.landed]
    return {
        "seed": seed,
        "drone0": summary(r0),
        "drone0_parked": parked,
        "drone1_to_deck": summary(r1a),
        "drone1": summary(r1b),
        "errors_m": errs,
        "both_within_15cm": len(errs) == 2 and all(e <= 0.15 for e in errs),
    }


def seat_truth(sim: Simulation, drone_id: str = "0") -> F64:
    return sim.drone(drone_id).T_world_body
