"""The mission's one composition: messages in, actions and messages out, no bus (the live service and
the lock-step evaluation both drive this object).

Inputs: ``DroneState``, ``TrackedPose`` (the tracker's fused pose), ``DroneVideoFrame`` (the pre-flight
match, the scene capture: the caller hands over the drone's newest frame before a start, the pre-flight
and the capture, or :meth:`no_video` when it could not get one), ``RoverPose`` (where the deck is),
``DroneDetection``, ``MapStats``, operator ``MissionCommand`` s, and the outcome of what it asked for
(a drone command's answer, the rover map for the pre-flight, whether the captured scene was stored).
Times are the caller's clock in seconds (monotonic live, simulated in lock-step).

Outputs, from :meth:`MissionPipeline.step`: :class:`Action` s of the state machine (drone commands,
the pre-flight, the capture, a rover drive); :meth:`preflight` turns the rover's map and the drone's
image into the seat estimate and the ``Handover`` the tracker starts from — the pre-flight counts as
done once a ``TrackedPose`` of that hand-over arrives; :meth:`capture` the scene keyframe;
:meth:`status` the ``MissionStatus``.
"""

from __future__ import annotations

import math
import uuid
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from resight import geometry, vehicles
from resight.render import PointMap
from resight.v1 import common_pb2, drone_pb2, map_pb2, mission_pb2, rover_pb2, tracker_pb2

from resight_mission.machine import FLYING_STATES, Action, MissionConfig, MissionMachine, Observation, State
from resight_mission.preflight import PreflightResult, preflight

F64 = npt.NDArray[np.float64]


@dataclass(frozen=True)
class MissionSetup:
    drone_id: str = "0"
    rover_id: str = "0"
    T_base_deck: F64 = field(default_factory=vehicles.T_base_deck)
    T_base_seat: F64 = field(default_factory=vehicles.T_base_seat)
    T_body_camera: F64 = field(default_factory=vehicles.T_body_camera)
    # The link's silence is counted on the pipeline's own steps: a gap between two steps longer than this
    # is the mission itself not running (a stalled process, a machine that froze), not evidence that the
    # drone is silent, so at most this much of it counts (the states sent meanwhile are still queued).
    max_step_gap_s: float = 0.5
    pose_timeout_s: float = 1.0  # a tracked pose older than this does not count
    handover_timeout_s: float = 10.0  # the tracker starts the track within this after the hand-over
    # after a restart the mission goes on once a fresh drone state and a tracked pose came, or this long
    resume_grace_s: float = 3.0
    # Where the drone waits when it does not start on the deck (world T_world_body); None: the seat.
    start_T_world_body: F64 | None = None
    # seat placement by hand: the σ the hand-over's covariance starts from (position m, yaw rad)
    seat_sigma_m: float = 0.01
    seat_sigma_rad: float = math.radians(1.0)
    # Where a drone that landed on the deck may sit: its centre within this of the deck's centre on each
    # axis (half the deck, 0.15 m, less half the drone). The pre-flight's fallback seats span it.
    landing_spread_m: float = 0.10
    deck_size_m: float = vehicles.DECK_SIZE_M  # square, centred on T_base_deck, its top at T_base_deck's z
    guard_height_m: float = vehicles.GUARD_HEIGHT_M  # the guards round the deck stand this high above it


@dataclass(frozen=True)
class PreflightInputs:
    image: npt.NDArray[np.uint8]
    intrinsics: common_pb2.CameraIntrinsics
    T_world_body_nominal: F64
    T_body_camera: F64
    min_points: int
    fallback_seats: tuple[F64, ...] = ()  # where to search from when the nominal seat's scene does not do
    deck_edges: tuple[F64, ...] = ()  # the deck guards' top edges (world): the drone's own rover, not matched

    def run(self, pmap: PointMap) -> PreflightResult:
        """Scene generation at the nominal seat, SIFT, the 2σ rule and the pose-offset search (pure)."""
        return preflight(
            self.image,
            pmap,
            self.T_world_body_nominal,
            self.T_body_camera,
            self.intrinsics,
            min_points=self.min_points,
            fallback_seats=self.fallback_seats,
            deck_edges=self.deck_edges,
        )


@dataclass
class _Latest:
    state: drone_pb2.DroneState | None = None
    fresh_state_t: float = -math.inf  # last state that was not stale
    pose: tracker_pb2.TrackedPose | None = None
    pose_t: float = -math.inf
    video: drone_pb2.DroneVideoFrame | None = None
    video_error: str = ""  # why there is no frame (see MissionPipeline.no_video); "" = none came yet
    rover: rover_pb2.RoverPose | None = None
    detection_t: float = -math.inf
    map_points: int = 0


class MissionPipeline:
    def __init__(self, config: MissionConfig, setup: MissionSetup | None = None) -> None:
        self.setup = setup or MissionSetup()
        self.machine = MissionMachine(config, drone_id=self.setup.drone_id)
        self.mission_id = ""
        self.latest = _Latest()
        self.busy = False  # a drone command is in flight
        self.rover_until = -math.inf  # a drive of ours is under way until
        self.last_preflight: PreflightResult | None = None
        self._outcome: str | None = None
        self._preflight: tuple[bool, str] | None = None
        self._handover: tuple[str, float, str] | None = None  # (id, sent at, reason) awaiting its pose
        self._scene: bool | None = None
        self._seen = 0
        self._silent_s = math.inf  # without a fresh DroneState, as of ``_counted_to``
        self._counted_to = -math.inf
        self._resumed_at: float | None = None  # restored from a checkpoint at; waiting for fresh inputs
        # where the drone touched down at the end of the last mission, rover base frame (T_base_body; it
        # moves with the rover); None before any landing and once the drone flies again
        self.touchdown_in_base: F64 | None = None
        self.nominal_from = ""  # where the last pre-flight's nominal seat came from (for its reason)

    # -- inputs -------------------------------------------------------------------------------
    def on_state(self, m: drone_pb2.DroneState, now: float) -> None:
        self.latest.state = m
        if not m.stale:  # a stale one (no datagram for drone_link's 0.35 s) changes nothing here
            self.latest.fresh_state_t = now
            self._silent_s = 0.0
            if m.flying and (self.machine.state == State.TAKEOFF or self.machine.state in FLYING_STATES):
                # off again after our take-off (a landing's states, and drone_link's motor-time belief
                # just after it, may still say "flying" in LANDING, LANDED and the next PREFLIGHT)
                self.touchdown_in_base = None

    def on_pose(self, m: tracker_pb2.TrackedPose, now: float) -> None:
        self.latest.pose, self.latest.pose_t = m, now
        h = self._handover
        if h is not None and m.handover_id == h[0]:
            self._handover = None
            self._preflight = (True, h[2])
        self._remember_touchdown(m)

    def on_video(self, m: drone_pb2.DroneVideoFrame) -> None:
        self.latest.video, self.latest.video_error = m, ""

    def no_video(self, reason: str) -> None:
        """The drone's newest frame was asked for and did not come (``reason`` says why): the frame kept
        from before is too old to stand for what the drone sees now, so it is dropped."""
        self.latest.video, self.latest.video_error = None, reason

    def _no_video_reason(self) -> str:
        e = self.latest.video_error
        return f"no drone video frame: {e}" if e else "no drone video frame yet"

    def on_rover(self, m: rover_pb2.RoverPose) -> None:
        """The rover's pose (where the deck is); ValueError names one that is no pose (kept out: every
        later step would fail on it)."""
        if m.HasField("T_world_base"):
            geometry.pose_to_T(m.T_world_base)  # raises naming a non-finite value or a zero quaternion
        self.latest.rover = m

    def on_detection(self, m: tracker_pb2.DroneDetection, now: float) -> None:
        if m.detected:
            self.latest.detection_t = now

    def on_stats(self, m: map_pb2.MapStats) -> None:
        self.latest.map_points = int(m.points)

    def command(self, cmd: mission_pb2.MissionCommand, now: float) -> mission_pb2.MissionCommandAck:
        """An operator's MissionCommand; ValueError names a command for a drone this mission does not fly."""
        d = self.setup.drone_id
        if cmd.drone_ids and d not in cmd.drone_ids:
            raise ValueError(f"unknown drone id(s) {list(cmd.drone_ids)}: this mission flies drone {d}")
        startable = self.machine.state in (State.IDLE, State.LANDED, State.FAILED)
        if cmd.kind == mission_pb2.MissionCommand.KIND_START and startable and self.latest.video is None:
            ok, why = False, f"{self._no_video_reason()}: the pre-flight needs the drone's camera"
        else:
            ok, why = self.machine.request(cmd.kind, self.observe(now, consume=False))
        if ok and cmd.kind == mission_pb2.MissionCommand.KIND_START:
            self.mission_id = uuid.uuid4().hex[:12]
            self._preflight, self._scene, self._handover = None, None, None
        return mission_pb2.MissionCommandAck(
            header=common_pb2.Header(),
            request_id=cmd.request_id,
            accepted=ok,
            error=why,
            mission_id=self.mission_id,
        )

    def command_sent(self) -> None:
        self.busy = True

    def command_done(self, outcome: str) -> None:
        """A drone command of ours ended: "ok" or the error text."""
        self._outcome, self.busy = outcome, False

    def command_acked(self, ack: drone_pb2.DroneCommandAck) -> None:
        """drone_link's answer to a command of ours."""
        Outcome = drone_pb2.DroneCommandAck.Outcome
        ok = ack.outcome == Outcome.OUTCOME_OK
        # an outcome none of ours (a newer drone_link's, garbage) is not OK: Outcome.Name raised on it in the
        # service's command thread, and the mission waited for that command's end for ever
        name = Outcome.Name(ack.outcome) if ack.outcome in Outcome.values() else f"outcome {ack.outcome}"
        self.command_done("ok" if ok else f"{name}: {ack.error}")

    def drive_started(self, duration_s: float, now: float) -> None:
        self.rover_until = now + duration_s + 1.0  # + the base coming to rest

    def drive_failed(self) -> None:
        self.rover_until = -math.inf

    # -- observation --------------------------------------------------------------------------------
    def deck(self) -> tuple[F64, float]:
        """The deck centre (world) and the rover's heading, from the rover's pose."""
        rover = self.latest.rover
        T_wb = (
            geometry.pose_to_T(rover.T_world_base)
            if rover is not None and rover.HasField("T_world_base")
            else np.eye(4)
        )
        T = T_wb @ self.setup.T_base_deck
        return T[:3, 3].copy(), geometry.yaw_of(T)

    def state_silent_s(self, now: float, consume: bool = True) -> float:
        """Seconds without a fresh DroneState up to ``now`` (inf before the first), counting at most
        ``max_step_gap_s`` of any gap between two counts; ``consume`` advances the count to ``now``."""
        mark = max(self._counted_to, self.latest.fresh_state_t)
        silent = self._silent_s + min(max(0.0, now - mark), self.setup.max_step_gap_s)
        if consume:
            self._silent_s, self._counted_to = silent, max(now, self._counted_to)
        return silent

    def observe(self, now: float, consume: bool = True) -> Observation:
        L, s = self.latest, self.setup
        st = L.state
        pose = L.pose if now - L.pose_t < s.pose_timeout_s else None
        deck, deck_yaw = self.deck()
        pos, yaw, sigma, lost = None, 0.0, math.inf, pose is None
        if pose is not None:
            pos = geometry.from_vec3(pose.position_m)
            yaw = pose.yaw_rad
            sigma = geometry.position_sigma_m(pose.covariance)
            lost = pose.lost
        outcome = self._outcome
        if consume:
            self._outcome = None
        self._check_handover(now)
        pf = self._preflight
        return Observation(
            t_s=now,
            flying=bool(st.flying) if st is not None else False,
            tof_m=float(st.tof_m) if st is not None else math.nan,
            height_m=float(st.height_m) if st is not None else math.nan,
            battery_pct=float(st.battery_pct) if st is not None else 0.0,
            state_silent_s=self.state_silent_s(now, consume),
            position_m=pos,
            yaw_rad=yaw,
            sigma_m=sigma,
            tracking_lost=lost,
            deck_m=deck,
            deck_yaw_rad=deck_yaw,
            command_busy=self.busy,
            last_outcome=outcome,
            rover_sees_drone=now - L.detection_t < 1.0,
            map_points=L.map_points,
            preflight_ok=None if pf is None else pf[0],
            preflight_reason="" if pf is None else pf[1],
            scene_sent=self._scene,
            rover_moving=now < self.rover_until,
        )

    def _check_handover(self, now: float) -> None:
        h = self._handover
        if h is not None and now - h[1] > self.setup.handover_timeout_s:
            self._handover = None
            self._preflight = (
                False,
                f"the tracker did not start the track from hand-over {h[0]} within {self.setup.handover_timeout_s:g} s",
            )

    # -- checkpoint ---------------------------------------------------------------------------------
    def snapshot(self) -> dict[str, object]:
        """The mission in flight as JSON-able data (:meth:`restore` goes on from it in a new process)."""
        return {
            "version": 1,
            "drone_id": self.setup.drone_id,
            "mission_id": self.mission_id,
            "rover_until": self.rover_until if math.isfinite(self.rover_until) else None,
            "machine": self.machine.snapshot(),
            # where the drone touched down last (rover base frame): the next pre-flight's nominal seat
            "touchdown_in_base": None if self.touchdown_in_base is None else self.touchdown_in_base.ravel().tolist(),
        }

    @property
    def resuming(self) -> bool:
        """Restored from a checkpoint and waiting for the first fresh inputs."""
        return self._resumed_at is not None

    def restore(self, snap: dict[str, object], now: float, *, too_old: str = "") -> None:
        """Go on with the mission of :meth:`snapshot` (ValueError: it is not one of this drone's). Until
        a fresh drone state and a tracked pose arrive (at most ``resume_grace_s``), the machine is not
        stepped: the restarted process has heard nothing yet, which is not the drone being silent.
        ``too_old``: why the mission cannot go on (the service was down too long): it ends FAILED."""
        if snap.get("version") != 1 or snap.get("drone_id") != self.setup.drone_id:
            raise ValueError(
                f"mission checkpoint is for drone {snap.get('drone_id')!r} (version {snap.get('version')!r}); "
                f"this mission flies drone {self.setup.drone_id!r} (version 1)"
            )
        machine = snap.get("machine")
        if not isinstance(machine, dict):
            raise ValueError("mission checkpoint has no machine state")
        td = snap.get("touchdown_in_base")
        touchdown = None
        if td is not None:
            try:
                touchdown = np.asarray(td, np.float64).reshape(4, 4)
            except (TypeError, ValueError):
                touchdown = None
            if touchdown is None or not np.all(np.isfinite(touchdown)):
                raise ValueError(f"mission checkpoint's touchdown_in_base is not a finite 4 x 4 pose: {td!r}")
        self.machine.restore(machine, now)
        self.mission_id = str(snap.get("mission_id", ""))
        until = snap.get("rover_until")
        self.rover_until = -math.inf if until is None else float(until)  # type: ignore[arg-type]
        if touchdown is not None:
            self.touchdown_in_base = touchdown
        self._seen = len(self.machine.history)
        if too_old and self.machine.state not in (State.IDLE, State.LANDED, State.FAILED, State.ABORTED):
            self.machine.end(now, too_old)
        if self.machine.state not in (State.IDLE, State.LANDED, State.FAILED, State.ABORTED):
            self._resumed_at = now
            self._silent_s, self._counted_to = 0.0, now

    def _waiting_after_restore(self, now: float) -> bool:
        t = self._resumed_at
        if t is None:
            return False
        L = self.latest
        if (L.fresh_state_t >= t and L.pose_t >= t) or now - t > self.setup.resume_grace_s:
            self._resumed_at = None
            self._silent_s, self._counted_to = 0.0, now
            return False
        return True

    def step(self, now: float) -> tuple[list[Action], bool]:
        """The machine's actions now, and whether a transition happened (publish the status)."""
        if self._waiting_after_restore(now):
            return [], False
        actions = self.machine.step(self.observe(now))
        changed = len(self.machine.history) != self._seen
        self._seen = len(self.machine.history)
        for a in actions:
            if a.kind == "drone" and a.command is not None and a.command.kind != drone_pb2.DroneCommand.KIND_EMERGENCY:
                self.command_sent()
            elif a.kind == "rover" and a.rover_twist is not None:
                self.drive_started(a.rover_twist[2], now)
        return actions, changed

    # -- the pre-flight and the capture ---------------------------------------------------------------
    def _T_world_base(self) -> F64:
        rover = self.latest.rover
        return geometry.pose_to_T(rover.T_world_base) if rover is not None else np.eye(4)

    def _remember_touchdown(self, m: tracker_pb2.TrackedPose) -> None:
        """While the drone lands and once it is down, its tracked pose is where the next pre-flight
        starts: kept in the rover's base frame (the deck carries it when the rover drives), on the deck's
        surface (the seat's height, level), the last one before the next take-off."""
        if self.machine.state not in (State.LANDING, State.LANDED) or m.lost or not m.HasField("T_world_body"):
            return
        T_base_body = geometry.inv_T(self._T_world_base()) @ geometry.pose_to_T(m.T_world_body)
        if not np.all(np.isfinite(T_base_body)):
            return
        yaw = geometry.yaw_of(T_base_body)
        seat_z = float(self.setup.T_base_seat[2, 3])
        self.touchdown_in_base = geometry.make_T(geometry.rot_z(yaw), (T_base_body[0, 3], T_base_body[1, 3], seat_z))

    def _touchdown_on_deck(self) -> F64 | None:
        """The remembered touchdown, when it lies on the deck (a drone landed in place elsewhere is not)."""
        T = self.touchdown_in_base
        if T is None:
            return None
        d = T[:2, 3] - self.setup.T_base_deck[:2, 3]
        return T if bool(np.all(np.abs(d) <= self.setup.landing_spread_m + 0.02)) else None

    def nominal_seat(self) -> F64:
        """Where the drone is expected before take-off: its known waiting place, or on the deck (from the
        rover's pose) where it touched down after the last mission, or its seat when it has not landed
        there yet (put on the deck by hand)."""
        if self.setup.start_T_world_body is not None:
            return self.setup.start_T_world_body
        touchdown = self._touchdown_on_deck()
        return self._T_world_base() @ (touchdown if touchdown is not None else self.setup.T_base_seat)

    def _nominal_from(self) -> str:
        if self.setup.start_T_world_body is not None:
            return "the waiting place"
        return "the last touchdown" if self._touchdown_on_deck() is not None else "the seat"

    def fallback_seats(self) -> tuple[F64, ...]:
        """Where else on the deck the pre-flight searches from when the nominal seat's scene does not do
        (world frame): the seat, the deck's centre and a ring around it at 0.6 × the landing spread
        (with the search's own reach they cover the deck), each level at the seat's height and heading,
        nearest the seat first; none for a drone that waits off the deck."""
        if self.setup.start_T_world_body is not None:
            return ()
        s = self.setup
        seat, deck = s.T_base_seat, s.T_base_deck
        r = 0.6 * s.landing_spread_m
        ring = [(dx, dy) for dx in (r, 0.0, -r) for dy in (0.0, r, -r) if (dx, dy) != (0.0, 0.0)]
        places = [(float(seat[0, 3]), float(seat[1, 3]))] + [
            (float(deck[0, 3]) + dx, float(deck[1, 3]) + dy) for dx, dy in [(0.0, 0.0), *ring]
        ]
        T_wb, nominal = self._T_world_base(), self.nominal_seat()
        out = []
        for x, y in places:
            T = T_wb @ geometry.make_T(seat[:3, :3], (x, y, float(seat[2, 3])))
            if float(np.linalg.norm(T[:2, 3] - nominal[:2, 3])) > 0.01:
                out.append(T)
        return tuple(out)

    def deck_edges(self) -> tuple[F64, ...]:
        """The top edges of the four guards round the deck (world, (2, 3) each, from the rover's pose): what
        the drone sees of its own rover, which the rover's reconstruction does not hold; none for a drone
        that waits off the deck."""
        if self.setup.start_T_world_body is not None:
            return ()
        s = self.setup
        h = s.deck_size_m / 2
        corners = np.array([[h, h], [h, -h], [-h, -h], [-h, h]])
        top = (
            np.column_stack([corners, np.full(4, s.guard_height_m), np.ones(4)])
            @ (self._T_world_base() @ s.T_base_deck).T
        )
        return tuple(np.stack([top[i, :3], top[(i + 1) % 4, :3]]) for i in range(4))

    def preflight_inputs(self) -> PreflightInputs | None:
        """What the pre-flight works on, taken now: the drone's latest frame and the nominal seat
        (None, and the pre-flight fails, when there is no frame yet)."""
        video = self.latest.video
        if video is None:
            self._preflight = (False, self._no_video_reason())
            return None
        image = np.asarray(geometry.image_array(video.image), dtype=np.uint8)
        # from the floor the drone's camera is 25 cm below the rover's: fewer of its features match the
        # generated scene than on the seat, right behind the rover's camera; 15 still fix a pose
        min_points = 30 if self.setup.start_T_world_body is None else 15
        self.nominal_from = self._nominal_from()
        return PreflightInputs(
            image,
            video.intrinsics,
            self.nominal_seat(),
            self.setup.T_body_camera,
            min_points,
            self.fallback_seats(),
            self.deck_edges(),
        )

    def preflight_done(self, res: PreflightResult, now: float) -> tracker_pb2.Handover | None:
        """The search's result: the Handover to publish (the pre-flight is done once the tracker's
        pose of it arrives), or None when the pre-flight failed (its reason goes to the machine)."""
        self.last_preflight = res
        if not res.ok:
            self._preflight = (False, f"{res.reason}; nominal: {self.nominal_from}")
            return None
        s = self.setup
        # the hand-over's uncertainty: the re-projection residual at the points' depth, never below
        # half the seat's placement σ (what is left after the search)
        zmed = float(np.median(np.linalg.norm(res.points_world - res.T_world_body[:3, 3], axis=1)))
        video = self.latest.video
        fx = float(video.intrinsics.fx) if video is not None and video.intrinsics.fx > 0 else 700.0
        sigma = max(0.5 * s.seat_sigma_m, res.score_px / fx * zmed)
        hid = f"{s.drone_id}-{self.mission_id or 'x'}-{uuid.uuid4().hex[:8]}"
        self._handover = (hid, now, f"{res.reason}; nominal: {self.nominal_from}")
        return tracker_pb2.Handover(
            header=common_pb2.Header(frame_id="world"),
            drone_id=s.drone_id,
            handover_id=hid,
            T_world_body=geometry.T_to_pose(res.T_world_body),
            covariance=[float(v) for v in (np.eye(3) * sigma * sigma).ravel()],
            yaw_var_rad2=(0.5 * s.seat_sigma_rad) ** 2,
            matched_points=int(res.points_world.shape[0]),
        )

    def preflight(self, pmap: PointMap, now: float) -> tracker_pb2.Handover | None:
        """:meth:`preflight_inputs` → the search (paper IV.A) → :meth:`preflight_done`, in one call."""
        inputs = self.preflight_inputs()
        return None if inputs is None else self.preflight_done(inputs.run(pmap), now)

    def preflight_failed(self, reason: str) -> None:
        self._preflight = (False, reason)

    def capture(self) -> map_pb2.MapKeyframe | None:
        """Paper Fig. 14: the drone's latest image at its fused pose, as a keyframe for the map store."""
        video, pose = self.latest.video, self.latest.pose
        if video is None or pose is None:
            return None
        T_wc = geometry.pose_to_T(pose.T_world_body) @ self.setup.T_body_camera
        return map_pb2.MapKeyframe(
            header=common_pb2.Header(stamp_ns=video.header.stamp_ns, frame_id="world"),
            keyframe_id=f"drone-{self.setup.drone_id}-{self.mission_id}-{video.header.stamp_ns}",
            vehicle_id=f"drone/{self.setup.drone_id}",
            source=map_pb2.MapKeyframe.SOURCE_DRONE,
            T_world_camera=geometry.T_to_pose(T_wc),
            intrinsics=video.intrinsics,
            color=video.image,
        )

    def capture_done(self, stored: bool) -> None:
        self._scene = stored

    def status(self, stamp_ns: int) -> mission_pb2.MissionStatus:
        m = self.machine
        return mission_pb2.MissionStatus(
            header=common_pb2.Header(stamp_ns=stamp_ns),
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
            holding=m.holding,
        )
