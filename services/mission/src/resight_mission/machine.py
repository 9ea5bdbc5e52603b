"""The mission state machine (paper III.C, Fig. 9 and 12): pure, step-driven, no I/O.

    IDLE → PREFLIGHT → TAKEOFF → LEAVE_ROVER → EXPLORE → CAPTURE → RETURN → APPROACH
         → OVER_DECK → DESCEND → LANDING → LANDED

Every call to :meth:`MissionMachine.step` takes one :class:`Observation` (what the drone, the
tracker and the rover know now) and returns the :class:`Action` s to carry out (drone commands,
pre-flight, scene capture, rover drive). Each transition is recorded with its reason. The same
object runs in the lock-step evaluation and in the live ``mission`` service.

Failsafes: tracking lost → hover and re-acquire (land in place when it does not come back within
``reacquire_timeout_s``); battery low → return; drone link silent (no fresh drone state for
``link_silence_s``, as :attr:`Observation.state_silent_s` counts it) → land; operator abort → hover or
land as asked; emergency → motors off.

Landing: the drone comes back to an approach point in front of the rover, where the rover's
camera sees it (its fused pose then carries the rover's observation, eq. 5), flies back over the
deck, recognises "above the deck" from the ToF jump (the range falls by the deck's height), and
descends in steps that also correct the horizontal error (a Tello ``go`` needs one axis ≥ 20 cm:
the descent supplies it, so centimetre corrections ride along), then lands.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from resight.geometry import wrap_angle
from resight.v1 import drone_pb2

F64 = npt.NDArray[np.float64]
Kind = drone_pb2.DroneCommand.Kind


class State(enum.StrEnum):
    IDLE = "IDLE"
    PREFLIGHT = "PREFLIGHT"
    TAKEOFF = "TAKEOFF"
    LEAVE_ROVER = "LEAVE_ROVER"
    EXPLORE = "EXPLORE"
    CAPTURE = "CAPTURE"
    RETURN = "RETURN"
    APPROACH = "APPROACH"
    OVER_DECK = "OVER_DECK"
    DESCEND = "DESCEND"
    LANDING = "LANDING"
    LANDED = "LANDED"
    HOVER_REACQUIRE = "HOVER_REACQUIRE"
    HOVERING = "HOVERING"  # operator's abort-and-hover: holds until told to land
    ABORTED = "ABORTED"  # emergency stop
    FAILED = "FAILED"  # refused or could not continue; the drone is on the ground


TERMINAL = frozenset({State.LANDED, State.ABORTED, State.FAILED})
FLYING_STATES = frozenset(
    {
        State.LEAVE_ROVER,
        State.EXPLORE,
        State.CAPTURE,
        State.RETURN,
        State.APPROACH,
        State.OVER_DECK,
        State.DESCEND,
        State.HOVER_REACQUIRE,
        State.HOVERING,
    }
)


@dataclass(frozen=True)
class Waypoint:
    """A place to fly to, world frame (metres); ``yaw_rad`` None keeps the current heading."""

    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float | None = None
    capture: bool = False  # take the scene here (paper Fig. 14)


@dataclass(frozen=True)
class MissionConfig:
    # Explore: up and over the tall cabinet of the default room to see the poster behind it.
    explore: tuple[Waypoint, ...] = (
        Waypoint(1.2, 0.0, 2.3, 0.0),
        Waypoint(3.9, 0.0, 2.3, 0.0),
        Waypoint(3.9, 0.0, 1.6, 0.0, capture=True),
    )
    # Way back, flown before the approach (over the cabinet again).
    return_path: tuple[Waypoint, ...] = (
        Waypoint(3.9, 0.0, 2.3, None),
        Waypoint(1.2, 0.0, 2.3, None),
    )
    leave_forward_m: float = 0.6  # from the deck to clear floor
    # Approach point in front of the deck, low enough to be inside the rover camera's view (its
    # vertical half-FOV is ~27°: 0.35 m above the deck at 1.5 m ahead is ~17° up).
    approach_forward_m: float = 1.5
    approach_height_m: float = 0.35  # above the deck
    over_deck_height_m: float = 0.55  # above the deck when flying back over it
    land_height_m: float = 0.40  # above the deck: land from here
    land_tolerance_m: float = 0.02  # horizontal error accepted for the final land
    # after max_corrections, the error still accepted (the 10 cm body stays on the 30 cm deck); beyond
    # it, up to max_corrections more, then land wherever it is
    land_anyway_m: float = 0.08
    max_descend_step_m: float = 0.35
    waypoint_tolerance_m: float = 0.20
    yaw_tolerance_rad: float = math.radians(4.0)
    cruise_speed_mps: float = 0.5
    # the longest leg of one ``go`` (drone_link refuses moves beyond its max_move_m, 3 m by default):
    # a farther waypoint is flown in legs, each re-planned from the estimate
    max_leg_m: float = 2.5
    settle_s: float = 1.2  # wait after each motion for the estimate to settle
    approach_settle_s: float = 2.5  # hover in front of the rover so its observation is fused
    deck_tof_jump_m: float = 0.12  # ToF change that means "deck below" vs "floor below"
    # the land decision checks what is below independently of the estimate: the surface under the
    # ToF (height − ToF) must be the deck's; when it is the floor the estimate is off, and the drone
    # goes back in front of the rover this many times before it lands where it is
    deck_misses_max: int = 3
    battery_return_pct: float = 25.0
    battery_min_takeoff_pct: float = 30.0
    link_silence_s: float = 2.0
    reacquire_timeout_s: float = 8.0
    blind_return_timeout_s: float = 90.0  # flying home unfixed this long → land
    max_corrections: int = 4
    max_sigma_m: float = 0.08  # fused position σ needed to leave the approach point
    # fused position σ needed to land; above it (VO lost over the deck, the locomotion model alone:
    # a 1.5 m go overshoots by ~15 %) the drone goes back in front of the rover, where the rover's
    # camera fixes its position again, at most ``landing_retries`` times
    land_max_sigma_m: float = 0.05
    landing_retries: int = 2
    # the scene is taken at a fused position σ of at most this (it paints the map's surfels from that
    # pose: taken 9 cm off at σ 4.6 cm, its colours moved the map's texture under the anchors that
    # later guided the landing, which then missed by 25 cm — lock-step hover drift seed 7); the drone
    # hovers up to ``capture_wait_s`` for it, then goes on without the scene
    capture_max_sigma_m: float = 0.015
    capture_wait_s: float = 6.0
    explore_enabled: bool = True
    # False: the drone starts on the floor beside the rover and flies to the deck (a second drone
    # taking its turn: it lands on the rover first, then flies its own mission from the deck)
    start_on_deck: bool = True
    # III.C "the rover moves while carrying out the mission": once the drone has left the deck, the
    # rover drives this far (m, forward; negative = back) and turns this much (rad) at
    # ``rover_speed_mps``; the drone comes back to the deck where the rover's pose says it now is
    rover_drive_m: float = 0.0
    rover_turn_rad: float = 0.0
    rover_speed_mps: float = 0.15
    rover_turn_rate_radps: float = 0.3


@dataclass
class Observation:
    t_s: float
    flying: bool
    tof_m: float
    battery_pct: float
    # seconds without a fresh DroneState (inf before the first): the link is silent once this reaches
    # ``link_silence_s``; one stale sample (drone_link's 0.35 s display mark) is not silence
    state_silent_s: float
    position_m: F64 | None  # fused drone pose, world
    yaw_rad: float
    sigma_m: float  # sqrt of the largest position variance
    tracking_lost: bool
    deck_m: F64  # deck centre (top surface), world, from the rover's pose
    deck_yaw_rad: float  # rover heading
    command_busy: bool  # a drone command is in flight
    last_outcome: str | None = None  # "ok" or an error text of the command just finished
    rover_sees_drone: bool = False
    map_points: int = 0
    preflight_ok: bool | None = None  # result of the pre-flight action, once done
    preflight_reason: str = ""
    scene_sent: bool | None = None  # result of the capture action, once done
    rover_moving: bool = False  # the rover is carrying out a drive of ours
    # the drone's own height above its take-off point (the Tello's ``h``: its barometer and IMU, which
    # do not follow the ground below as the ToF does); NaN when unknown
    height_m: float = math.nan


@dataclass(frozen=True)
class Action:
    kind: str  # "drone" | "preflight" | "capture" | "rover"
    command: drone_pb2.DroneCommand | None = None
    reason: str = ""
    # "rover": (linear m/s, angular rad/s, duration s) for the rover's base
    rover_twist: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class Transition:
    t_s: float
    from_state: State
    to_state: State
    reason: str


@dataclass
class MissionMachine:
    config: MissionConfig = field(default_factory=MissionConfig)
    drone_id: str = "0"
    state: State = State.IDLE
    history: list[Transition] = field(default_factory=list)
    _waiting: bool = False  # a command of ours is in flight
    _ready_at_s: float = 0.0  # settle until
    _plan: list[Waypoint] = field(default_factory=list)
    _tof_deck_m: float | None = None
    # the deck's surface below the take-off point's height reading (``height_m − tof_m`` over the deck)
    _surface_deck_m: float | None = None
    _capture_wait_s: float | None = None  # when the drone started hovering for a σ good enough for the scene
    _deck_misses: int = 0
    _corrections: int = 0
    _lost_since_s: float | None = None
    _resume: State | None = None
    _request: str | None = None
    _seq: int = 0
    _action_pending: bool = False  # pre-flight / capture in progress
    _entered_s: float = 0.0
    _land_sent: bool = False
    _retries: int = 0  # landings given up for an uncertain position (back to the approach)
    _blind_since_s: float | None = None  # flying home on the locomotion model since
    last_land_error: str = ""
    # what the ToF saw below on the way down to the last touchdown (judged without the estimate, see
    # _below): "deck", "floor", "higher", or "" when it could not tell
    landed_over: str = ""
    # what the state waits for at the last step, "<what>: <detail>" ("" when it is not waiting): in
    # the status for the operator, logged by the service when <what> changes
    holding: str = ""

    _resumed: bool = False  # restored from a checkpoint: the first step re-issues what was lost
    _unconfirmed_takeoff_s: float | None = None  # restored in TAKEOFF at: the take-off may never have gone out

    # -- checkpoint ---------------------------------------------------------------------------------
    def snapshot(self) -> dict[str, object]:
        """Everything the mission in flight needs to go on in another process (JSON-able). Times are
        the caller's clock (monotonic live: one clock for every process of the host)."""
        return {
            "state": self.state.value,
            "history": [[t.t_s, t.from_state.value, t.to_state.value, t.reason] for t in self.history],
            "plan": [[w.x_m, w.y_m, w.z_m, w.yaw_rad, w.capture] for w in self._plan],
            "tof_deck_m": self._tof_deck_m,
            "surface_deck_m": self._surface_deck_m,
            "deck_misses": self._deck_misses,
            "landed_over": self.landed_over,
            "corrections": self._corrections,
            "lost_since_s": self._lost_since_s,
            "resume": self._resume.value if self._resume is not None else None,
            "seq": self._seq,
            "entered_s": self._entered_s,
            "retries": self._retries,
            "blind_since_s": self._blind_since_s,
            "action_pending": self._action_pending,
        }

    def restore(self, snap: dict[str, object], now_s: float) -> None:
        """Go on from :meth:`snapshot` at ``now_s``. What was in flight when the process died is lost
        with it: a drone command's answer (drone_link still carries the command out; the next step
        waits a settle time and re-plans from the estimate), a land (sent again), the pre-flight or
        the capture (run again). ValueError names a checkpoint that does not fit."""

        def num(key: str, default: float | None) -> float | None:
            v = snap.get(key, default)
            return None if v is None else float(v)  # type: ignore[arg-type]

        try:
            state = State(str(snap["state"]))
            history = [Transition(float(t), State(a), State(b), str(r)) for t, a, b, r in snap["history"]]  # type: ignore[attr-defined]
            plan = [
                Waypoint(float(x), float(y), float(z), None if yaw is None else float(yaw), bool(cap))
                for x, y, z, yaw, cap in snap["plan"]  # type: ignore[attr-defined]
            ]
            resume = None if snap["resume"] is None else State(str(snap["resume"]))
            tof, lost, blind = num("tof_deck_m", None), num("lost_since_s", None), num("blind_since_s", None)
            corrections, seq, retries = (
                int(num("corrections", 0) or 0),
                int(num("seq", 0) or 0),
                int(num("retries", 0) or 0),
            )
            entered = num("entered_s", now_s)
            surface, misses = num("surface_deck_m", None), int(num("deck_misses", 0) or 0)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"mission checkpoint does not fit this mission machine: {exc!r}") from None
        self.state, self.history, self._plan, self._resume = state, history, plan, resume
        self._tof_deck_m, self._lost_since_s, self._blind_since_s = tof, lost, blind
        self._corrections, self._retries = corrections, retries
        self._surface_deck_m, self._deck_misses = surface, misses
        self.landed_over = str(snap.get("landed_over", ""))
        self._seq = seq + 1000  # never reuse a request id of the process before
        self._entered_s = now_s if entered is None else entered
        self._action_pending = bool(snap.get("action_pending", False))
        self._waiting, self._land_sent, self._request = False, False, None
        self._ready_at_s = now_s + self.config.settle_s
        self._resumed = state not in TERMINAL and state != State.IDLE

    def end(self, t_s: float, reason: str) -> None:
        """The mission is over without a step (a checkpoint too old to go on from): FAILED, with why."""
        self.history.append(Transition(t_s, self.state, State.FAILED, reason))
        self.state, self._resumed, self._action_pending = State.FAILED, False, False

    def _after_restore(self, obs: Observation) -> list[Action] | None:
        """The first step after :meth:`restore`: re-issue what the process before had in flight."""
        self._resumed = False
        if self.state == State.PREFLIGHT:
            self._action_pending = True
            return [Action("preflight", reason="mission service restarted: the pre-flight again")]
        if self.state == State.CAPTURE:
            self._action_pending = True
            return [Action("capture", reason="mission service restarted: the scene again")]
        if self.state == State.TAKEOFF:
            # the take-off may or may not have gone out: wait a while for the drone to fly
            self._unconfirmed_takeoff_s = obs.t_s
        return None

    # -- operator -------------------------------------------------------------------------------
    def request(self, kind: int, obs: Observation | None = None) -> tuple[bool, str]:
        """An operator's mission command; returns (accepted, reason when refused)."""
        MC = _mission_kinds()
        if kind == MC["START"]:
            if self.state not in (State.IDLE, State.LANDED, State.FAILED):
                return False, f"mission already running (state {self.state})"
            if obs is not None:
                why = self.refusal(obs)
                if why:
                    return False, why
            self._request = "start"
            return True, ""
        if self.state in TERMINAL or self.state == State.IDLE:
            if kind == MC["EMERGENCY"]:
                self._request = "emergency"
                return True, ""
            return False, f"no mission in flight (state {self.state})"
        self._request = {
            MC["ABORT_HOVER"]: "hover",
            MC["ABORT_LAND"]: "land",
            MC["LAND_NOW"]: "land",
            MC["EMERGENCY"]: "emergency",
        }.get(kind)
        if self._request is None:
            return False, f"unknown mission command kind {kind}"
        return True, ""

    def refusal(self, obs: Observation) -> str:
        """Why a mission cannot start now ("" when it can)."""
        c = self.config
        if obs.map_points <= 0:
            return "no map yet: the rover has not reconstructed anything"
        if obs.state_silent_s >= c.link_silence_s:
            return "drone link silent: no fresh drone state"
        if obs.flying:
            return "drone is flying, not on the deck"
        if not math.isfinite(obs.tof_m) or obs.tof_m > c.deck_tof_jump_m:
            return f"drone not on the deck (ToF {obs.tof_m:.2f} m)" if c.start_on_deck else "drone not landed"
        if obs.battery_pct < c.battery_min_takeoff_pct:
            return f"battery too low for a mission: {obs.battery_pct:.0f} % < {c.battery_min_takeoff_pct:.0f} %"
        return ""

    # -- helpers ----------------------------------------------------------------------------------
    def _go_to(self, state: State, obs: Observation, reason: str) -> None:
        self.history.append(Transition(obs.t_s, self.state, state, reason))
        self.state = state
        self._entered_s = obs.t_s

    def _cmd(self, kind: int, **fields: object) -> Action:
        self._seq += 1
        cmd = drone_pb2.DroneCommand(
            drone_id=self.drone_id,
            request_id=f"mission-{self._seq}",
            kind=drone_pb2.DroneCommand.Kind.ValueType(kind),
            operator="mission",
        )
        for name, value in fields.items():
            if name == "target_m":
                t = np.asarray(value, dtype=np.float64)
                cmd.target_m.x, cmd.target_m.y, cmd.target_m.z = float(t[0]), float(t[1]), float(t[2])
            else:
                setattr(cmd, name, value)
        self._waiting = kind not in (Kind.KIND_EMERGENCY,)
        return Action("drone", cmd, reason=str(fields.get("reason", "")))

    def _go_body(self, d_world: F64, yaw_rad: float, reason: str) -> Action | None:
        """A ``go`` for a world displacement, or None when it is too small for the SDK."""
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        body = np.array([c * d_world[0] + s * d_world[1], -s * d_world[0] + c * d_world[1], d_world[2]])
        n = float(np.linalg.norm(body))
        if n > self.config.max_leg_m:
            body = body * (self.config.max_leg_m / n)
        if np.all(np.abs(body) < 0.205):
            return None
        return self._cmd(Kind.KIND_GO, target_m=body, speed_mps=self.config.cruise_speed_mps)

    def _fly_to(self, wp: Waypoint, obs: Observation) -> tuple[Action | None, bool]:
        """One command towards a waypoint; (None, True) once there."""
        assert obs.position_m is not None
        c = self.config
        if wp.yaw_rad is not None:
            dyaw = wrap_angle(wp.yaw_rad - obs.yaw_rad)
            if abs(dyaw) > c.yaw_tolerance_rad:
                return self._cmd(Kind.KIND_ROTATE, angle_rad=float(np.clip(dyaw, -math.pi, math.pi))), False
        d = np.array([wp.x_m, wp.y_m, wp.z_m]) - obs.position_m
        if float(np.linalg.norm(d)) < c.waypoint_tolerance_m:
            return None, True
        act = self._go_body(d, obs.yaw_rad, "waypoint")
        return act, act is None

    def _deck_frame(self, obs: Observation, forward_m: float, height_m: float) -> F64:
        c, s = math.cos(obs.deck_yaw_rad), math.sin(obs.deck_yaw_rad)
        return np.asarray(obs.deck_m + np.array([c * forward_m, s * forward_m, height_m]), dtype=np.float64)

    # -- the step -----------------------------------------------------------------------------------
    def step(self, obs: Observation) -> list[Action]:
        """Advance on one observation; returns what to do now."""
        acts: list[Action] = []
        c = self.config
        self.holding = ""
        if self._waiting and not obs.command_busy:
            self._waiting = False
            self._ready_at_s = obs.t_s + (c.settle_s if obs.last_outcome == "ok" else 0.3)
            if obs.last_outcome not in (None, "ok") and self.state not in TERMINAL:
                self._on_command_error(obs, obs.last_outcome)
        req, self._request = self._request, None
        if req is not None:
            acts += self._operator(req, obs)
            if acts:
                return acts
        if self.state in TERMINAL or self.state in (State.IDLE, State.HOVERING):
            return acts
        if self._resumed:
            again = self._after_restore(obs)
            if again is not None:
                return again
        if self.state in FLYING_STATES:
            fail = self._failsafes(obs)
            if fail is not None:
                return fail
        if self._waiting or self._action_pending and self.state not in (State.PREFLIGHT, State.CAPTURE):
            return acts
        if obs.t_s < self._ready_at_s:
            return acts
        handler = getattr(self, f"_s_{self.state.value.lower()}")
        out: list[Action] = handler(obs)
        return out

    def _operator(self, req: str, obs: Observation) -> list[Action]:
        if req == "start":
            self.history.clear()
            self._plan, self._corrections, self._tof_deck_m = [], 0, None
            self._retries, self._deck_misses, self._surface_deck_m = 0, 0, None
            self._capture_wait_s = None
            self.landed_over = ""
            self._blind_since_s = None
            self._go_to(State.PREFLIGHT, obs, "operator started the mission")
            self._action_pending = True
            return [Action("preflight", reason="render the map at the seat, SIFT, pose-offset search")]
        if req == "emergency":
            self._go_to(State.ABORTED, obs, "operator emergency stop: motors off")
            self._waiting = False
            return [self._cmd(Kind.KIND_EMERGENCY)]
        if req == "hover":
            self._go_to(State.HOVERING, obs, "operator abort: hover in place")
            return [self._cmd(Kind.KIND_HOVER, duration_s=2.0)] if obs.flying and not obs.command_busy else []
        if req == "land":
            if not obs.flying:
                self._go_to(State.FAILED, obs, "operator abort: already on the ground")
                return []
            return self._land(obs, "operator abort: land in place")
        return []

    def _failsafes(self, obs: Observation) -> list[Action] | None:
        c = self.config
        if obs.state_silent_s >= c.link_silence_s:
            return self._land(
                obs,
                f"drone link silent: no fresh drone state for {obs.state_silent_s:.1f} s "
                f"(limit {c.link_silence_s:g} s): land",
            )
        if self._blind_since_s is not None:
            # flying home on the locomotion model: not "lost" until the rover's camera or the map fix it
            if obs.position_m is not None and not obs.tracking_lost and obs.sigma_m <= c.max_sigma_m:
                self._blind_since_s = None
            elif obs.t_s - self._blind_since_s > c.blind_return_timeout_s:
                self._blind_since_s = None
                return self._land(obs, f"not re-acquired within {c.blind_return_timeout_s:g} s of flying home: land")
            elif obs.position_m is not None:
                if self.state == State.HOVER_REACQUIRE:  # the pose had stopped altogether: it is back
                    resume = self._resume or State.RETURN
                    self._go_to(resume, obs, "a pose again: flying home on the locomotion model")
                    self._plan = self._plan if resume in (State.EXPLORE, State.RETURN) else []
                return None
        if obs.tracking_lost or obs.position_m is None:
            if self.state != State.HOVER_REACQUIRE:
                self._resume = self.state
                self._lost_since_s = obs.t_s
                self._go_to(State.HOVER_REACQUIRE, obs, "tracking lost: hover and re-acquire")
                return [] if obs.command_busy else [self._cmd(Kind.KIND_HOVER, duration_s=1.0)]
            assert self._lost_since_s is not None
            if obs.t_s - self._lost_since_s > c.reacquire_timeout_s:
                if self._resume in (State.EXPLORE, State.CAPTURE, State.RETURN) and obs.position_m is not None:
                    # out where the rover never mapped: nothing here to re-acquire on. Fly the way
                    # home on the locomotion model (its overshoots out and back largely cancel); the
                    # map near the rover and the rover's camera fix the position again there
                    self._blind_since_s = obs.t_s
                    self._go_to(
                        State.RETURN,
                        obs,
                        f"tracking not re-acquired within {c.reacquire_timeout_s:g} s away from the map: "
                        "fly home on the locomotion model",
                    )
                    self._plan = list(c.return_path)
                    return []
                return self._land(obs, f"tracking not re-acquired within {c.reacquire_timeout_s:g} s: land in place")
            return [] if (obs.command_busy or self._waiting) else [self._cmd(Kind.KIND_HOVER, duration_s=1.0)]
        if self.state == State.HOVER_REACQUIRE:
            resume = self._resume or State.RETURN
            self._go_to(resume, obs, "tracking re-acquired")
            self._plan = self._plan if resume in (State.EXPLORE, State.RETURN) else []
        if obs.battery_pct < c.battery_return_pct and self.state in (State.EXPLORE, State.CAPTURE):
            self._go_to(State.RETURN, obs, f"battery low ({obs.battery_pct:.0f} % < {c.battery_return_pct:.0f} %)")
            self._plan = list(c.return_path)
        return None

    def _on_command_error(self, obs: Observation, error: str) -> None:
        if self.state == State.TAKEOFF:
            self._go_to(State.FAILED, obs, f"take-off failed: {error}")
        elif self.state == State.LANDING:
            self._land_sent = False  # refused (e.g. the link still busy with a hover): send it again
            self.last_land_error = error
        # a refused move (geofence, range) is re-planned on the next step

    # -- states ---------------------------------------------------------------------------------------
    def _s_preflight(self, obs: Observation) -> list[Action]:
        if obs.preflight_ok is None:
            return []
        self._action_pending = False
        if not obs.preflight_ok:
            self._go_to(State.FAILED, obs, f"pre-flight failed: {obs.preflight_reason}")
            return []
        self._tof_deck_m = obs.tof_m
        self._go_to(State.TAKEOFF, obs, f"pre-flight: {obs.preflight_reason}")
        return [self._cmd(Kind.KIND_TAKEOFF)]

    def _s_takeoff(self, obs: Observation) -> list[Action]:
        if not obs.flying:
            t = self._unconfirmed_takeoff_s
            if t is not None and obs.t_s - t > 8.0:
                self._unconfirmed_takeoff_s = None
                self._go_to(State.FAILED, obs, "mission service restarted and the drone never took off")
            return []
        self._unconfirmed_takeoff_s = None
        self._tof_deck_m = obs.tof_m
        surface = _surface_m(obs)  # the deck's when the drone rose from it, the floor's otherwise
        if math.isfinite(surface):
            self._surface_deck_m = surface if self.config.start_on_deck else surface + float(obs.deck_m[2])
        if not self.config.start_on_deck:
            self._go_to(State.APPROACH, obs, f"airborne from the floor (ToF {obs.tof_m:.2f} m): head for the rover")
            return []
        self._go_to(State.LEAVE_ROVER, obs, f"airborne, ToF over the deck {obs.tof_m:.2f} m")
        return [
            self._cmd(
                Kind.KIND_MOVE,
                direction=drone_pb2.DroneCommand.DIRECTION_FORWARD,
                distance_m=self.config.leave_forward_m,
            )
        ]

    def _s_leave_rover(self, obs: Observation) -> list[Action]:
        c = self.config
        assert self._tof_deck_m is not None
        if obs.tof_m - self._tof_deck_m < c.deck_tof_jump_m:
            if obs.t_s - self._entered_s > 30.0:
                return self._land(obs, "ToF never showed the floor within 30 s: land")
            return [self._cmd(Kind.KIND_MOVE, direction=drone_pb2.DroneCommand.DIRECTION_FORWARD, distance_m=0.2)]
        reason = f"left the rover: ToF {self._tof_deck_m:.2f} → {obs.tof_m:.2f} m (floor below)"
        if c.rover_drive_m != 0.0 or c.rover_turn_rad != 0.0:
            reason += f"; the rover drives on {c.rover_drive_m:.2f} m"
        if c.explore_enabled and c.explore:
            self._go_to(State.EXPLORE, obs, reason)
            self._plan = list(c.explore)
        else:
            self._go_to(State.APPROACH, obs, reason + "; exploration off")
        return self._rover_drive()

    def _rover_drive(self) -> list[Action]:
        """The rover drives on while the drone is away (III.C), when the mission asks for it."""
        c = self.config
        if c.rover_drive_m == 0.0 and c.rover_turn_rad == 0.0:
            return []
        duration = max(abs(c.rover_drive_m) / c.rover_speed_mps, abs(c.rover_turn_rad) / c.rover_turn_rate_radps)
        twist = (c.rover_drive_m / duration, c.rover_turn_rad / duration, duration)
        why = (
            f"rover drives on {c.rover_drive_m:.2f} m, turns {math.degrees(c.rover_turn_rad):.0f}° "
            "while the drone is away"
        )
        return [Action("rover", reason=why, rover_twist=twist)]

    def _follow(self, obs: Observation, done: State, reason: str) -> list[Action]:
        while self._plan:
            wp = self._plan[0]
            act, arrived = self._fly_to(wp, obs)
            if not arrived:
                return [act] if act is not None else []
            if wp.capture and self.state == State.EXPLORE:
                c = self.config
                if self._capture_wait_s is None:
                    self._capture_wait_s = obs.t_s
                if obs.sigma_m > c.capture_max_sigma_m and obs.t_s - self._capture_wait_s < c.capture_wait_s:
                    self.holding = (
                        f"the scene: position σ {obs.sigma_m * 100:.1f} cm, needs ≤ {c.capture_max_sigma_m * 100:.1f}"
                    )
                    return [self._cmd(Kind.KIND_HOVER, duration_s=0.5)]
                self._capture_wait_s = None
                self._plan.pop(0)
                self._go_to(State.CAPTURE, obs, f"at ({wp.x_m:.1f}, {wp.y_m:.1f}, {wp.z_m:.1f}): take the scene")
                if obs.sigma_m > c.capture_max_sigma_m:
                    why = (
                        f"scene not taken: position σ {obs.sigma_m * 100:.1f} cm after {c.capture_wait_s:.0f} s, "
                        f"at most {c.capture_max_sigma_m * 100:.1f} cm (it would paint the map off its surfels)"
                    )
                    nxt = State.EXPLORE if self._plan else State.RETURN
                    self._go_to(nxt, obs, why)
                    if nxt == State.RETURN:
                        self._plan = list(self.config.return_path)
                        return self._follow(obs, State.APPROACH, "path flown: head for the rover")
                    continue
                self._action_pending = True
                return [Action("capture", reason="drone image + fused pose → map store")]
            self._plan.pop(0)
        self._go_to(done, obs, reason)
        return []

    def _s_hover_reacquire(self, obs: Observation) -> list[Action]:
        return []  # the failsafes hover, time the re-acquire and leave this state

    def _s_explore(self, obs: Observation) -> list[Action]:
        return self._follow(obs, State.RETURN, "exploration done")

    def _s_capture(self, obs: Observation) -> list[Action]:
        if obs.scene_sent is None:
            return []
        self._action_pending = False
        self._go_to(
            State.EXPLORE if self._plan else State.RETURN,
            obs,
            "scene sent to the map store" if obs.scene_sent else "scene not stored; going on",
        )
        if self.state == State.RETURN:
            self._plan = list(self.config.return_path)
        return []

    def _s_return(self, obs: Observation) -> list[Action]:
        return self._follow(obs, State.APPROACH, "path flown: head for the rover")

    def _s_approach(self, obs: Observation) -> list[Action]:
        c = self.config
        assert obs.position_m is not None
        if obs.rover_moving:  # the deck is not where it will be: wait for the rover to stop
            self._entered_s = obs.t_s
            self.holding = "the rover: its drive is not over"
            return [self._cmd(Kind.KIND_HOVER, duration_s=0.5)]
        target = self._deck_frame(obs, c.approach_forward_m, c.approach_height_m)
        wp = Waypoint(float(target[0]), float(target[1]), float(target[2]), yaw_rad=obs.deck_yaw_rad)
        act, arrived = self._fly_to(wp, obs)
        if not arrived:
            d = float(np.linalg.norm(target - obs.position_m))
            self.holding = f"the approach point: {d:.2f} m away"
            return [act] if act is not None else []
        if obs.t_s - self._entered_s < c.approach_settle_s:
            self.holding = f"settling: {obs.t_s - self._entered_s:.1f} of {c.approach_settle_s:.1f} s"
            return [self._cmd(Kind.KIND_HOVER, duration_s=0.5)]
        if obs.sigma_m > c.max_sigma_m:
            self.holding = (
                f"a position fix: σ {obs.sigma_m * 100:.1f} cm > {c.max_sigma_m * 100:.0f} cm "
                f"(rover sees drone: {obs.rover_sees_drone})"
            )
            return [self._cmd(Kind.KIND_HOVER, duration_s=0.5)]
        self._corrections = 0
        surface = _surface_m(obs)  # the floor here: the deck's surface is its height above it, a reference
        if math.isfinite(surface):  # seconds old at the land decision whatever the height reading drifted
            self._surface_deck_m = surface + float(obs.deck_m[2])
        self._go_to(
            State.OVER_DECK,
            obs,
            f"in front of the rover (rover sees drone: {obs.rover_sees_drone}, σ {obs.sigma_m * 100:.1f} cm)",
        )
        target = self._deck_frame(obs, 0.0, c.over_deck_height_m)
        act = self._go_body(target - obs.position_m, obs.yaw_rad, "over the deck")
        return [act] if act is not None else []

    def _below(self, obs: Observation) -> tuple[str, float] | None:
        """What the ToF sees below, judged without the estimate: ("deck" | "floor" | "higher", the
        surface's height relative to the deck's), from the drone's own height above its take-off
        point minus the ToF; None when either is unknown."""
        if self._surface_deck_m is None:
            return None
        surface = _surface_m(obs)
        if not math.isfinite(surface):
            return None
        rel = surface - self._surface_deck_m
        jump = self.config.deck_tof_jump_m
        return ("floor" if rel < -jump else "higher" if rel > jump else "deck"), rel

    def _s_over_deck(self, obs: Observation) -> list[Action]:
        c = self.config
        assert obs.position_m is not None
        # Over the floor the ToF reads the height above the floor; over the deck it reads less by the
        # deck's height: that jump says "deck below" (III.C). The drone's own height reading (above
        # its take-off point) gives the jump without the estimate; the estimate's height above the
        # floor stands in when that reading is missing.
        below = self._below(obs)
        floor_reading_m = float(obs.position_m[2])
        if below is not None:
            over, why = below[0] == "deck", f"the surface below is {below[1] * 100:+.0f} cm from the deck's"
        else:
            over = math.isfinite(obs.tof_m) and obs.tof_m < floor_reading_m - c.deck_tof_jump_m
            why = f"{floor_reading_m - obs.tof_m:.2f} m below the floor reading"
        if over:
            self._corrections = 0
            self._go_to(State.DESCEND, obs, f"above the deck: ToF {obs.tof_m:.2f} m, {why}")
            return self._s_descend(obs)
        self._corrections += 1
        if self._corrections > 3 * c.max_corrections:
            self._deck_misses += 1
            if self._deck_misses > c.deck_misses_max:
                return self._land(obs, f"no ToF jump where the deck should be after {c.deck_misses_max} returns: land")
            self._go_to(
                State.HOVER_REACQUIRE,
                obs,
                f"no ToF jump where the deck should be: hover and re-acquire (miss {self._deck_misses} of "
                f"{c.deck_misses_max})",
            )
            self._resume, self._lost_since_s = State.APPROACH, obs.t_s
            return []
        target = self._deck_frame(obs, 0.0, c.over_deck_height_m)
        d = target - obs.position_m
        act = self._go_body(d, obs.yaw_rad, "over the deck")
        if act is None:  # nearly there but no jump yet: a small step up while correcting (a Tello
            # ``go`` needs one axis ≥ 20 cm: the climb supplies it whatever the height error is)
            up = d.copy()
            up[2] = max(d[2] + 0.21, 0.21)
            act = self._go_body(up, obs.yaw_rad, "over the deck")
        return [act] if act is not None else []

    def _s_descend(self, obs: Observation) -> list[Action]:
        c = self.config
        assert obs.position_m is not None
        err = obs.deck_m[:2] - obs.position_m[:2]
        h = obs.tof_m if math.isfinite(obs.tof_m) and obs.tof_m < 1.5 else obs.position_m[2] - obs.deck_m[2]
        e = float(np.hypot(*err))
        below = self._below(obs)
        if below is not None and below[0] != "deck":  # the estimate says deck, the ToF says otherwise
            what = "the floor" if below[0] == "floor" else "something higher than the deck"
            seen = f"ToF {obs.tof_m:.2f} m sees {what} ({below[1] * 100:+.0f} cm from the deck's surface)"
            self._deck_misses += 1
            if self._deck_misses > c.deck_misses_max:
                return self._land(obs, f"{seen} after {c.deck_misses_max} returns to the rover: land where it is")
            self._go_to(
                State.APPROACH,
                obs,
                f"{seen} where the estimate puts the deck, {e * 100:.1f} cm off: back in front of the rover "
                f"(miss {self._deck_misses} of {c.deck_misses_max})",
            )
            return []
        if obs.sigma_m > c.land_max_sigma_m and self._retries < c.landing_retries:
            self._retries += 1
            self._go_to(
                State.APPROACH,
                obs,
                f"position σ {obs.sigma_m * 100:.0f} cm too uncertain to land: back in front of the rover "
                f"(retry {self._retries} of {c.landing_retries})",
            )
            return []
        enough = self._corrections >= c.max_corrections and (
            e <= c.land_anyway_m or self._corrections >= 2 * c.max_corrections
        )
        if h <= c.land_height_m + 0.05 and (e <= c.land_tolerance_m or enough):
            return self._land(obs, f"{h:.2f} m above the deck, {e * 100:.1f} cm off its centre: land")
        if h > c.land_height_m + 0.05:
            dz = -min(c.max_descend_step_m, max(0.21, h - c.land_height_m))
        else:
            dz = 0.21 if e < 0.2 else 0.0
            self._corrections += 1
        act = self._go_body(np.array([err[0], err[1], dz]), obs.yaw_rad, "descend")
        return [act] if act is not None else []

    def _land(self, obs: Observation, reason: str) -> list[Action]:
        """Go to LANDING; the land command goes out as soon as no other command is in flight."""
        self._go_to(State.LANDING, obs, reason)
        self._note_below(obs)
        self._land_sent = False
        if self._waiting or obs.command_busy:
            return []
        self._land_sent = True
        return [self._cmd(Kind.KIND_LAND)]

    def _note_below(self, obs: Observation) -> None:
        """Keep what the ToF sees below on the way down (above the firmware's 0.1 m floor of it)."""
        below = self._below(obs)
        if below is not None and obs.tof_m > 0.15:
            self.landed_over = below[0]

    def _s_landing(self, obs: Observation) -> list[Action]:
        if obs.flying:
            self._note_below(obs)
        if not obs.flying:
            self._go_to(State.LANDED, obs, "on the ground")
            return []
        if not self._land_sent and not obs.command_busy:
            self._land_sent = True
            return [self._cmd(Kind.KIND_LAND)]
        return []


def _surface_m(obs: Observation) -> float:
    """The height of the surface under the ToF relative to the take-off point's (NaN when unknown)."""
    if not (math.isfinite(obs.height_m) and math.isfinite(obs.tof_m)):
        return math.nan
    return obs.height_m - obs.tof_m


def _mission_kinds() -> dict[str, int]:
    from resight.v1 import mission_pb2

    K = mission_pb2.MissionCommand.Kind
    return {n.removeprefix("KIND_"): K.Value(n) for n in K.keys()}


# Exploration profiles. "poster": up and over the tall cabinet to see the poster (Fig. 14);
# "short": out, up, take a scene, back (the landing experiment's sequence, Fig. 12); "none".
PROFILES: dict[str, tuple[tuple[Waypoint, ...], tuple[Waypoint, ...]]] = {
    "poster": (MissionConfig().explore, MissionConfig().return_path),
    "short": ((Waypoint(1.3, 0.0, 1.5, 0.0, capture=True),), ()),
    "none": ((), ()),
}


def mission_config(profile: str, **overrides: object) -> MissionConfig:
    if profile not in PROFILES:
        raise ValueError(f"unknown exploration profile {profile!r} (choose from {', '.join(PROFILES)})")
    explore, back = PROFILES[profile]
    fields: dict[str, object] = {"explore": explore, "return_path": back, "explore_enabled": bool(explore)}
    fields.update(overrides)
    return MissionConfig(**fields)  # type: ignore[arg-type]
