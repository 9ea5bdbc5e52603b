"""The mission state machine against a small kinematic world: every command is flown as asked
(a perfect drone, a perfect tracker), so what is tested is the machine's logic — the order of the
states, the reasons, the landing geometry and each failsafe — not the vehicles' errors (those are
the lock-step tests')."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from resight.v1 import drone_pb2, mission_pb2
from resight_mission.machine import MissionConfig, MissionMachine, Observation, State, Waypoint

Kind = drone_pb2.DroneCommand.Kind
MC = mission_pb2.MissionCommand.Kind
DECK = np.array([0.0, 0.0, 0.24])
DIRS = {drone_pb2.DroneCommand.DIRECTION_FORWARD: (1, 0, 0), drone_pb2.DroneCommand.DIRECTION_BACK: (-1, 0, 0)}


class World:
    """Kinematic stand-in: a drone that flies every command exactly, a deck at the origin."""

    def __init__(self, machine: MissionMachine) -> None:
        self.m = machine
        self.t = 0.0
        self.pos = np.array([0.0365, 0.0, 0.2605])
        self.yaw = 0.0
        self.flying = False
        self.battery = 90.0
        self.link_cut_at: float | None = None  # no fresh drone state since
        self.lost = False
        self.outcome: str | None = None
        self.sent: list[drone_pb2.DroneCommand] = []
        self.preflight: bool | None = None
        self.scene: bool | None = None
        self.takeoff_z: float | None = None  # the drone's height reading counts from here
        self.reports_height = True
        self.estimate_error = np.zeros(3)  # the tracker's estimate minus the truth
        self.sigma = 0.01  # the tracker's position σ

    def tof(self) -> float:
        over_deck = abs(self.pos[0] - DECK[0]) < 0.15 and abs(self.pos[1] - DECK[1]) < 0.15
        return float(self.pos[2] - (DECK[2] if over_deck else 0.0) - 0.0205)

    def height(self) -> float:
        """The Tello's ``h``: above its take-off point, whatever is below."""
        if not self.reports_height or self.takeoff_z is None or not self.flying:
            return math.nan
        return float(self.pos[2] - self.takeoff_z)

    def obs(self) -> Observation:
        out, self.outcome = self.outcome, None
        return Observation(
            t_s=self.t,
            flying=self.flying,
            tof_m=self.tof(),
            battery_pct=self.battery,
            state_silent_s=0.0 if self.link_cut_at is None else self.t - self.link_cut_at,
            position_m=self.pos + self.estimate_error,
            yaw_rad=self.yaw,
            sigma_m=self.sigma,
            tracking_lost=self.lost,
            deck_m=DECK,
            deck_yaw_rad=0.0,
            command_busy=False,
            last_outcome=out,
            map_points=1000,
            preflight_ok=self.preflight,
            preflight_reason="test seat",
            scene_sent=self.scene,
            height_m=self.height(),
        )

    def apply(self, cmd: drone_pb2.DroneCommand) -> None:
        self.sent.append(cmd)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        if cmd.kind == Kind.KIND_TAKEOFF:
            self.takeoff_z = float(self.pos[2])
            self.flying, self.pos = True, self.pos + [0, 0, 0.8]
        elif cmd.kind == Kind.KIND_LAND:
            self.flying = False
            self.pos[2] = (DECK[2] if self.tof() < self.pos[2] - 0.1 else 0.0) + 0.0205
        elif cmd.kind == Kind.KIND_MOVE:
            d = np.array(DIRS[cmd.direction], float) * cmd.distance_m
            self.pos = self.pos + [c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]]
        elif cmd.kind == Kind.KIND_GO:
            d = np.array([cmd.target_m.x, cmd.target_m.y, cmd.target_m.z])
            self.pos = self.pos + [c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]]
        elif cmd.kind == Kind.KIND_ROTATE:
            self.yaw += cmd.angle_rad
        self.outcome = "ok"

    def step(self) -> None:
        """One machine step, its actions carried out."""
        for a in self.m.step(self.obs()):
            if a.kind == "drone" and a.command is not None:
                self.apply(a.command)
            elif a.kind == "preflight":
                self.preflight = True
            elif a.kind == "capture":
                self.scene = True

    def run(self, steps: int = 400, dt: float = 0.5, hook: object = None) -> None:
        for _ in range(steps):
            self.step()
            self.t += dt
            if callable(hook):
                hook(self)
            if self.m.state in (State.LANDED, State.FAILED, State.ABORTED):
                return


def machine(**kw: object) -> MissionMachine:
    cfg = MissionConfig(explore=(Waypoint(1.2, 0.0, 1.4, 0.0, capture=True),), return_path=(), **kw)  # type: ignore[arg-type]
    return MissionMachine(cfg)


def started(**kw: object) -> World:
    m = machine(**kw)
    w = World(m)
    ok, why = m.request(MC.KIND_START, w.obs())
    assert ok, why
    return w


def test_full_sequence_lands_on_the_deck_centre() -> None:
    w = started()
    w.run()
    seq = [t.to_state for t in w.m.history]
    assert seq == [
        State.PREFLIGHT,
        State.TAKEOFF,
        State.LEAVE_ROVER,
        State.EXPLORE,
        State.CAPTURE,
        State.RETURN,
        State.APPROACH,
        State.OVER_DECK,
        State.DESCEND,
        State.LANDING,
        State.LANDED,
    ]
    assert not w.flying
    assert np.hypot(*(w.pos[:2] - DECK[:2])) <= MissionConfig().land_tolerance_m + 1e-9
    assert w.pos[2] == pytest.approx(DECK[2] + 0.0205)
    reasons = {t.to_state: t.reason for t in w.m.history}
    assert "floor below" in reasons[State.EXPLORE]
    assert "ToF" in reasons[State.DESCEND]
    # a go always has one axis of at least 20 cm (the SDK refuses anything smaller)
    for c in w.sent:
        if c.kind == Kind.KIND_GO:
            assert max(abs(c.target_m.x), abs(c.target_m.y), abs(c.target_m.z)) >= 0.2


@pytest.mark.parametrize(
    ("change", "why"),
    [
        ({"map_points": 0}, "no map"),
        ({"tof_m": 0.9}, "not on the deck"),
        ({"battery_pct": 12.0}, "battery"),
        ({"flying": True}, "flying"),
        ({"state_silent_s": math.inf}, "link"),
    ],
)
def test_impossible_missions_are_refused_with_the_reason(change: dict[str, object], why: str) -> None:
    m = machine()
    obs = World(m).obs()
    for k, v in change.items():
        setattr(obs, k, v)
    ok, reason = m.request(MC.KIND_START, obs)
    assert not ok and why in reason
    assert m.state == State.IDLE


def test_tracking_lost_away_from_the_map_flies_home_blind_and_lands_on_the_deck() -> None:
    """Lost while exploring where the rover never mapped: re-acquiring there cannot work, so after the
    timeout the drone flies the way home on the locomotion model, and the track comes back near the
    rover (the map, the rover's camera); it lands on the deck, not behind the cabinet."""
    w = started(reacquire_timeout_s=3.0)

    def lose(world: World) -> None:
        if world.m.state == State.EXPLORE:
            world.lost = True
        if world.m.state == State.APPROACH:
            world.lost = False  # the rover's camera sees it again

    w.run(hook=lose)
    tr = [(t.from_state, t.to_state, t.reason) for t in w.m.history]
    home = [t for t in tr if "fly home on the locomotion model" in t[2]]
    assert home and home[0][0] == State.HOVER_REACQUIRE and home[0][1] == State.RETURN
    assert w.m.state == State.LANDED
    assert np.hypot(*(w.pos[:2] - DECK[:2])) <= MissionConfig().land_tolerance_m + 1e-9


def test_no_pose_at_all_while_flying_home_blind_hovers_and_goes_on_when_a_pose_is_back() -> None:
    """Flying home on the locomotion model, the pose stops altogether (a tracker or map store restarting):
    hover; when a pose is back — still flagged lost, as the locomotion model's is — the way home goes on
    (this once killed the mission's loop: HOVER_REACQUIRE reached the state handlers)."""
    w = started(reacquire_timeout_s=3.0)
    phase = {"gone": 0}

    def lose(world: World) -> None:
        if world.m.state == State.EXPLORE:
            world.lost = True
        if world.m.state == State.RETURN and phase["gone"] == 0 and world.m._blind_since_s is not None:
            phase["gone"] = 1  # no pose at all for a few steps
        if phase["gone"] == 1 and world.m.state == State.HOVER_REACQUIRE:
            phase["gone"] = 2
        if world.m.state == State.APPROACH:
            world.lost = False

    real_obs = w.obs

    def obs() -> Observation:
        o = real_obs()
        if phase["gone"] == 1:
            o.position_m, o.sigma_m = None, math.inf
        return o

    w.obs = obs  # type: ignore[method-assign]
    w.run(hook=lose)
    tr = [(t.from_state, t.to_state) for t in w.m.history]
    assert phase["gone"] == 2
    assert (State.RETURN, State.HOVER_REACQUIRE) in tr
    back = [t for t in w.m.history if t.from_state == State.HOVER_REACQUIRE and t.to_state == State.RETURN]
    assert any(t.reason.startswith("a pose again") for t in back), w.m.history
    assert w.m.state == State.LANDED
    assert np.hypot(*(w.pos[:2] - DECK[:2])) <= MissionConfig().land_tolerance_m + 1e-9


def test_tracking_lost_hovers_then_lands_when_it_does_not_come_back() -> None:
    w = started(reacquire_timeout_s=3.0)

    def lose(world: World) -> None:
        if world.m.state == State.LEAVE_ROVER:
            world.lost = True

    w.run(hook=lose)
    seq = [t.to_state for t in w.m.history]
    i = seq.index(State.HOVER_REACQUIRE)
    assert seq[i + 1] == State.LANDING and "not re-acquired" in w.m.history[i + 1].reason
    assert w.sent[-1].kind == Kind.KIND_LAND
    # only hovers and the land went out while the track was lost
    lost_cmds = w.sent[[c.kind for c in w.sent].index(Kind.KIND_HOVER) :]
    assert {c.kind for c in lost_cmds} <= {Kind.KIND_HOVER, Kind.KIND_LAND}


def test_tracking_reacquired_resumes_the_mission() -> None:
    w = started()
    lost_at: list[float] = []

    def blip(world: World) -> None:
        if world.m.state == State.EXPLORE and not lost_at:
            lost_at.append(world.t)
            world.lost = True
        elif lost_at and world.t > lost_at[0] + 1.5:
            world.lost = False

    w.run(hook=blip)
    seq = [t.to_state for t in w.m.history]
    i = seq.index(State.HOVER_REACQUIRE)
    assert seq[i + 1] == State.EXPLORE and w.m.history[i + 1].reason == "tracking re-acquired"
    assert w.m.state == State.LANDED


def test_battery_low_returns() -> None:
    w = started()

    def drain(world: World) -> None:
        if world.m.state == State.EXPLORE:
            world.battery = 20.0

    w.run(hook=drain)
    tr = next(t for t in w.m.history if t.from_state == State.EXPLORE)
    assert tr.to_state == State.RETURN and "battery low" in tr.reason
    assert w.m.state == State.LANDED


def test_link_silent_lands() -> None:
    w = started()

    def cut(world: World) -> None:
        if world.m.state == State.EXPLORE and world.link_cut_at is None:
            world.link_cut_at = world.t

    w.run(hook=cut)
    tr = w.m.history[-2]
    assert tr.to_state == State.LANDING and "link silent" in tr.reason
    assert w.sent[-1].kind == Kind.KIND_LAND and w.m.state == State.LANDED


@pytest.mark.parametrize(
    ("kind", "state", "last"),
    [
        (MC.KIND_ABORT_HOVER, State.HOVERING, Kind.KIND_HOVER),
        (MC.KIND_ABORT_LAND, State.LANDED, Kind.KIND_LAND),
        (MC.KIND_EMERGENCY, State.ABORTED, Kind.KIND_EMERGENCY),
    ],
)
def test_operator_abort_ends_hovering_or_landed(kind: int, state: State, last: int) -> None:
    w = started()

    def abort(world: World) -> None:
        if world.m.state == State.EXPLORE and world.m.history[-1].to_state == State.EXPLORE:
            ok, _ = world.m.request(kind)
            assert ok

    w.run(steps=60, hook=abort)
    assert w.m.state == state
    assert w.sent[-1].kind == last
    if state == State.HOVERING:
        assert w.flying  # hovering, never flying blind: no motion command after the abort
        i = [t.to_state for t in w.m.history].index(State.HOVERING)
        assert "operator" in w.m.history[i].reason
    # a landed drone cannot be told to abort again
    if state == State.LANDED:
        ok, why = w.m.request(MC.KIND_ABORT_HOVER)
        assert not ok and "no mission" in why


def test_a_refused_land_is_sent_again_until_the_drone_is_down() -> None:
    """drone_link refuses a land while its hover is still running ("busy"): the machine must not give up."""
    w = started(reacquire_timeout_s=2.0)
    refusals = [0]
    real_apply = w.apply

    def apply(cmd: drone_pb2.DroneCommand) -> None:
        if cmd.kind == Kind.KIND_LAND and refusals[0] < 2:
            refusals[0] += 1
            w.sent.append(cmd)
            w.outcome = "OUTCOME_REJECTED: busy: KIND_HOVER still running"
            return
        real_apply(cmd)

    w.apply = apply  # type: ignore[method-assign]

    def lose(world: World) -> None:
        if world.m.state == State.EXPLORE:
            world.lost = True

    w.run(hook=lose)
    assert refusals[0] == 2
    assert w.m.state == State.LANDED and not w.flying
    assert [c.kind for c in w.sent].count(Kind.KIND_LAND) == 3


def test_overshooting_the_deck_is_corrected_without_giving_up() -> None:
    """The go back over the deck overshoots by 19 cm and ends 3 cm above the target height (a go of
    1.5 m overshoots by ~15 %, Table I): the correction must still be a valid go (one axis ≥ 20 cm),
    not nothing until the machine gives up on the deck."""

    class Overshoot(World):
        done = False

        def apply(self, cmd: drone_pb2.DroneCommand) -> None:
            super().apply(cmd)
            if cmd.kind == Kind.KIND_GO and self.m.state == State.OVER_DECK and not self.done:
                self.done = True
                self.pos = np.array([DECK[0] - 0.19, DECK[1] + 0.01, self.pos[2] + 0.03])

    m = machine()
    w = Overshoot(m)
    assert m.request(MC.KIND_START, w.obs())[0]
    w.run()
    seq = [t.to_state for t in m.history]
    assert w.done and State.HOVER_REACQUIRE not in seq, [(t.to_state, t.reason) for t in m.history]
    assert seq[-3:] == [State.DESCEND, State.LANDING, State.LANDED]
    assert np.hypot(*(w.pos[:2] - DECK[:2])) <= MissionConfig().land_tolerance_m + 1e-9


def test_rover_drive_is_asked_once_and_the_approach_waits_for_it() -> None:
    import dataclasses

    class Driving(World):
        twists: list[tuple[float, float, float]] = []
        moving_steps = 0
        held = 0

        def obs(self) -> Observation:
            return dataclasses.replace(super().obs(), rover_moving=self.moving_steps > 0)

        def run(self, steps: int = 400, dt: float = 0.5, hook: object = None) -> None:
            for _ in range(steps):
                acts = self.m.step(self.obs())
                for a in acts:
                    if a.kind == "rover" and a.rover_twist is not None:
                        self.twists.append(a.rover_twist)
                        self.moving_steps = 40  # 20 s: still driving when the drone is back
                    elif a.kind == "drone" and a.command is not None:
                        if self.moving_steps > 0 and self.m.state == State.APPROACH:
                            assert a.command.kind == Kind.KIND_HOVER, "flew to a deck that is still moving"
                            self.held += 1
                        self.apply(a.command)
                    elif a.kind == "preflight":
                        self.preflight = True
                    elif a.kind == "capture":
                        self.scene = True
                self.moving_steps = max(0, self.moving_steps - 1)
                self.t += dt
                if self.m.state in (State.LANDED, State.FAILED, State.ABORTED):
                    return

    m = machine(rover_drive_m=0.5)
    w = Driving(m)
    assert m.request(MC.KIND_START, w.obs())[0]
    w.run()
    assert len(w.twists) == 1
    v, omega, duration = w.twists[0]
    assert v * duration == pytest.approx(0.5) and omega == 0.0 and v == pytest.approx(0.15)
    assert m.state == State.LANDED
    assert w.held > 0  # it reached the approach while the rover still drove, and held


def test_too_uncertain_to_land_goes_back_to_the_rover_then_lands() -> None:
    """VO lost over the deck: σ grows with the locomotion model alone. The machine does not land on
    a guess; it flies back in front of the rover (whose camera fixes the position) and tries again."""
    import dataclasses

    class Uncertain(World):
        approaches = 0

        def obs(self) -> Observation:
            o = super().obs()
            # σ 20 cm over the deck on the first pass only
            first_pass = self.approaches <= 1
            if self.m.state in (State.DESCEND, State.OVER_DECK) and first_pass:
                return dataclasses.replace(o, sigma_m=0.20)
            return o

    m = machine()
    w = Uncertain(m)
    assert m.request(MC.KIND_START, w.obs())[0]

    def count(world: object) -> None:
        assert isinstance(world, Uncertain)
        world.approaches = sum(t.to_state == State.APPROACH for t in m.history)

    w.run(hook=count)
    seq = [t.to_state for t in m.history]
    retry = [t for t in m.history if "too uncertain to land" in t.reason]
    assert len(retry) == 1 and retry[0].from_state == State.DESCEND and retry[0].to_state == State.APPROACH
    assert "σ 20 cm" in retry[0].reason
    assert seq.count(State.APPROACH) == 2 and seq[-1] == State.LANDED
    assert np.hypot(*(w.pos[:2] - DECK[:2])) <= MissionConfig().land_tolerance_m + 1e-9


def test_still_uncertain_after_the_retries_lands_anyway() -> None:
    import dataclasses

    class Always(World):
        def obs(self) -> Observation:
            o = super().obs()
            return dataclasses.replace(o, sigma_m=0.20) if self.m.state == State.DESCEND else o

    m = machine(landing_retries=2)
    w = Always(m)
    assert m.request(MC.KIND_START, w.obs())[0]
    w.run(steps=800)
    assert sum("too uncertain to land" in t.reason for t in m.history) == 2
    assert m.state == State.LANDED  # never hovering forever over the rover: it lands on its best guess


class OffOverTheDeck(World):
    """The estimate goes wrong on the way back (VO over the deck, a wrong anchor): 50 cm off in x and
    20 cm high, with a small σ, until ``fixed_after`` returns to the rover have put it right."""

    fixed_after = 10**6

    def obs(self) -> Observation:
        back = sum(t.to_state == State.APPROACH for t in self.m.history)
        wrong = self.m.state in (State.APPROACH, State.OVER_DECK, State.DESCEND) and back <= self.fixed_after
        self.estimate_error = np.array([0.5, 0.0, 0.2]) if wrong else np.zeros(3)
        return super().obs()


def test_a_wrong_estimate_over_the_floor_is_caught_by_the_tof_and_not_landed_on() -> None:
    """The chaos run's 51 cm landing: the estimate said "over the deck, 0.2 cm off" with σ 1.6 cm
    while the drone hung over the floor. The ToF reads the floor there; the drone's own height
    reading says the surface below is 24 cm under the deck's, so it does not descend there; once the
    rover's fix puts the estimate right it lands on the deck."""
    m = machine()
    w = OffOverTheDeck(m)
    w.fixed_after = 2
    assert m.request(MC.KIND_START, w.obs())[0]
    w.run(steps=1200)
    assert m.state == State.LANDED
    assert np.hypot(*(w.pos[:2] - DECK[:2])) <= MissionConfig().land_tolerance_m + 1e-9
    # never a descent over the floor; the way back to the rover came from the ToF's verdict
    assert not any(t.to_state == State.DESCEND and "+0 cm" not in t.reason for t in m.history)
    refixes = [t for t in m.history if "no ToF jump" in t.reason]
    assert len(refixes) == 2 and all(t.to_state == State.HOVER_REACQUIRE for t in refixes)


def test_a_deck_never_found_ends_in_a_landing_after_the_misses_not_an_endless_circle() -> None:
    m = machine(deck_misses_max=3)
    w = OffOverTheDeck(m)  # never fixed
    assert m.request(MC.KIND_START, w.obs())[0]
    w.run(steps=3000)
    misses = [t for t in m.history if "no ToF jump" in t.reason]
    assert [t.to_state for t in misses] == [State.HOVER_REACQUIRE] * 3 + [State.LANDING]
    assert "miss 3 of 3" in misses[2].reason and "after 3 returns: land" in misses[3].reason
    assert m.state == State.LANDED


def test_without_the_height_reading_the_estimate_alone_decides_and_lands_on_the_floor() -> None:
    """The same wrong estimate with no height reading: the fall-back (the estimate's height above
    the floor) sees a 22 cm jump and lands 50 cm off — what the check above prevents."""
    m = machine()
    w = OffOverTheDeck(m)
    w.reports_height = False
    assert m.request(MC.KIND_START, w.obs())[0]
    w.run(steps=1200)
    assert m.state == State.LANDED
    assert abs(w.pos[0] - DECK[0] + 0.5) < 0.03 and w.pos[2] < 0.05  # on the floor, 50 cm off


def test_the_tof_seeing_the_floor_at_the_land_decision_goes_back_then_lands_where_it_is() -> None:
    """Sliding off during the descent (the estimate drifts 40 cm once the descent began): each time
    the ToF shows the floor the drone goes back in front of the rover; after deck_misses_max returns
    it lands where it is rather than circling until the battery is gone."""

    class Slides(World):
        def obs(self) -> Observation:
            self.estimate_error = np.array([0.4, 0.0, 0.0]) if self.m.state == State.DESCEND else np.zeros(3)
            return super().obs()

    m = machine(deck_misses_max=2)
    w = Slides(m)
    assert m.request(MC.KIND_START, w.obs())[0]
    w.run(steps=1500)
    misses = [t for t in m.history if "sees the floor" in t.reason]
    assert [t.to_state for t in misses] == [State.APPROACH, State.APPROACH, State.LANDING]
    assert "-24 cm from the deck's surface" in misses[0].reason and "miss 1 of 2" in misses[0].reason
    assert "land where it is" in misses[-1].reason
    assert m.state == State.LANDED and m.landed_over == "floor"  # the service then knows the deck is free


def test_the_height_reading_drifting_does_not_fool_the_deck_check() -> None:
    """A barometric height drifts: 15 cm by the time the drone is back. The deck's surface is taken
    again from the floor at the approach point, so the check still sees the deck where it is."""

    class Drifts(World):
        def height(self) -> float:
            h = super().height()
            back = any(t.to_state == State.RETURN for t in self.m.history)
            return h + 0.15 if back else h

    m = machine()
    w = Drifts(m)
    assert m.request(MC.KIND_START, w.obs())[0]
    w.run()
    assert m.state == State.LANDED and not any("where the estimate puts the deck" in t.reason for t in m.history)
    assert m.landed_over == "deck"
    assert np.hypot(*(w.pos[:2] - DECK[:2])) <= MissionConfig().land_tolerance_m + 1e-9
    assert m._surface_deck_m == pytest.approx(0.15, abs=1e-9)


def test_the_deck_surface_survives_a_restart() -> None:
    m = machine()
    w = World(m)
    assert m.request(MC.KIND_START, w.obs())[0]
    w.run(hook=lambda world: None, steps=8)  # airborne, leaving the rover
    assert m.state not in (State.PREFLIGHT, State.TAKEOFF)
    snap = json.loads(json.dumps(m.snapshot()))
    assert snap["surface_deck_m"] == pytest.approx(0.0, abs=1e-9)
    m2 = machine()
    m2.restore(snap, now_s=w.t)
    assert m2._surface_deck_m == pytest.approx(0.0, abs=1e-9)


def test_a_far_waypoint_is_flown_in_legs_no_longer_than_max_leg_m() -> None:
    """drone_link refuses a move beyond its max_move_m: a 4.4 m leg goes out as 2.5 m + the rest."""
    m = MissionMachine(MissionConfig(max_leg_m=2.5))
    obs = World(m).obs()
    obs.position_m = np.array([0.0, 0.0, 1.0])
    act, arrived = m._fly_to(Waypoint(4.0, 0.0, 2.8), obs)
    assert not arrived and act is not None and act.command is not None
    t = act.command.target_m
    assert math.hypot(t.x, t.y, t.z) == pytest.approx(2.5, abs=1e-9)
    assert t.z / t.x == pytest.approx(1.8 / 4.0)  # the leg points at the waypoint
    obs.position_m = np.array([2.3, 0.0, 1.77])  # after the first leg: the rest fits in one
    act, _ = m._fly_to(Waypoint(4.0, 0.0, 2.8), obs)
    assert act is not None and act.command is not None
    t = act.command.target_m
    assert (t.x, t.y, t.z) == pytest.approx((1.7, 0.0, 1.03))


# -- the checkpoint: a mission survives its process ----------------------------------------------


def fly_until(w: World, state: State, dt: float = 0.5) -> None:
    for _ in range(400):
        if w.m.state == state:
            return
        w.step()
        w.t += dt
    raise AssertionError(f"never reached {state}; at {w.m.state}")


def reborn(w: World) -> MissionMachine:
    """The machine's checkpoint through JSON into a new machine, restored at the world's time."""
    snap = json.loads(json.dumps(w.m.snapshot()))
    m = machine()
    m.restore(snap, w.t)
    return m


@pytest.mark.parametrize("at", [State.LEAVE_ROVER, State.EXPLORE, State.RETURN, State.APPROACH, State.DESCEND])
def test_a_mission_restored_in_flight_goes_on_to_the_deck(at: State) -> None:
    w = World(machine())
    assert w.m.request(MC.KIND_START, w.obs())[0]
    fly_until(w, at)
    before = [t.to_state for t in w.m.history]
    w.m = reborn(w)
    assert w.m.state == at and [t.to_state for t in w.m.history] == before
    w.run()
    assert w.m.state == State.LANDED
    assert np.hypot(*(w.pos[:2] - DECK[:2])) <= 0.02 + 1e-9
    # every request id after the restart is new: drone_link never takes one for a repeat of another
    ids = [c.request_id for c in w.sent]
    assert len(ids) == len(set(ids))


def test_restored_in_preflight_runs_the_preflight_again_and_in_capture_the_capture() -> None:
    w = World(machine())
    assert w.m.request(MC.KIND_START, w.obs())[0]
    w.m.step(w.obs())  # → PREFLIGHT, the pre-flight asked (and lost with the process)
    assert w.m.state == State.PREFLIGHT
    m = reborn(w)
    assert [a.kind for a in m.step(w.obs())] == ["preflight"]
    w.m, w.preflight = m, True  # the pre-flight asked again is done
    fly_until(w, State.CAPTURE)
    w.scene = None
    w.m = reborn(w)
    assert [a.kind for a in w.m.step(w.obs())] == ["capture"]


def test_restored_in_takeoff_waits_for_the_drone_to_fly_then_fails_on_the_deck() -> None:
    w = World(machine())
    assert w.m.request(MC.KIND_START, w.obs())[0]
    w.preflight = True
    w.m.step(w.obs())
    w.m.step(w.obs())
    assert w.m.state == State.TAKEOFF
    w.m = reborn(w)  # the take-off never went out: the drone stays on the deck
    t_restored = w.t
    for _ in range(20):
        assert w.m.step(w.obs()) == []
        if w.t - t_restored < 8.0:
            assert w.m.state == State.TAKEOFF
        w.t += 0.5
    assert w.m.state == State.FAILED and "never took off" in w.m.history[-1].reason


def test_a_checkpoint_of_another_machine_is_refused_by_name() -> None:
    m = machine()
    with pytest.raises(ValueError, match="does not fit"):
        m.restore({"state": "SOARING", "history": [], "plan": [], "resume": None}, 0.0)


def _at_capture_point(w: World) -> bool:
    return bool(w.m.state == State.EXPLORE and np.linalg.norm(w.pos[:2] - [1.2, 0.0]) < 0.05 and w.pos[2] > 1.3)


def test_the_scene_waits_for_a_good_position_and_is_then_taken() -> None:
    """At the capture point with σ 3 cm the drone hovers; σ falls to 1 cm after 2 s: the scene goes."""
    w = started()
    arrived: list[float] = []

    def hook(w: World) -> None:
        if not arrived and _at_capture_point(w):
            arrived.append(w.t)
        w.sigma = 0.03 if not arrived or w.t < arrived[0] + 2.0 else 0.01

    w.run(hook=hook)
    reasons = [(t.to_state, t.reason) for t in w.m.history]
    cap = [t for t in w.m.history if t.to_state == State.CAPTURE]
    assert len(cap) == 1 and cap[0].t_s >= arrived[0] + 2.0, reasons
    assert (State.RETURN, "scene sent to the map store") in reasons
    hovers = [c for c in w.sent if c.kind == Kind.KIND_HOVER]
    assert hovers  # it held there while it waited
    assert w.m.state == State.LANDED and w.scene is True


def test_the_scene_is_not_taken_from_a_poor_position_and_the_mission_goes_on() -> None:
    w = started()
    w.sigma = 0.03
    w.run()
    after = [t for t in w.m.history if t.from_state == State.CAPTURE]
    assert len(after) == 1 and after[0].to_state == State.RETURN
    assert after[0].reason.startswith("scene not taken: position σ 3.0 cm after 6 s"), after[0].reason
    assert w.scene is None  # no capture was asked
    assert w.m.state == State.LANDED
    assert float(np.hypot(*(w.pos[:2] - DECK[:2]))) < 0.05
