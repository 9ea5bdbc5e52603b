"""Each failsafe's trigger and timing, with explicit times: the pipeline's count of the link's silence and
the pose's age, and the machine's answer to them (when it hovers, when it lands, when it resumes).

Link silent = no *fresh* DroneState for ``link_silence_s`` (2 s); drone_link's stale mark (0.35 s
without a datagram) is for display and triggers nothing. Track lost = no pose for ``pose_timeout_s`` or a
pose marked lost: hover at once, land in place when not re-acquired within ``reacquire_timeout_s``."""

from __future__ import annotations

import math

import numpy as np
import pytest
from resight import geometry
from resight.v1 import drone_pb2, mission_pb2, tracker_pb2
from resight_mission.machine import MissionConfig, MissionMachine, State, Waypoint
from resight_mission.pipeline import MissionPipeline, MissionSetup

from .test_machine import World

Kind = drone_pb2.DroneCommand.Kind
DT = 0.1  # the live service's step (RATE_HZ 10)


def state(stale: bool) -> drone_pb2.DroneState:
    return drone_pb2.DroneState(drone_id="0", flying=True, tof_m=1.2, battery_pct=80.0, stale=stale)


def pose(lost: bool = False) -> tracker_pb2.TrackedPose:
    return tracker_pb2.TrackedPose(
        drone_id="0",
        position_m=geometry.vec3(np.array([0.5, 0.0, 1.2])),
        covariance=[float(v) for v in (np.eye(3) * 0.01**2).ravel()],
        lost=lost,
    )


def flying_pipeline(**config: object) -> MissionPipeline:
    """A pipeline whose machine is out exploring towards a far waypoint (every step sends a go)."""
    P = MissionPipeline(MissionConfig(**config), MissionSetup())  # type: ignore[arg-type]
    P.machine.state = State.EXPLORE
    P.machine._plan = [Waypoint(3.0, 0.0, 1.2, 0.0)]
    return P


def run_until_landing(P: MissionPipeline, steps: int, fresh_until_s: float, stale_after: bool = True) -> float:
    """Steps of DT with a pose every step and a fresh state until ``fresh_until_s`` (stale ones after,
    as drone_link keeps publishing); each drone command answered at once. The time LANDING was entered."""
    for k in range(steps):
        t = k * DT
        if t <= fresh_until_s + 1e-9 or stale_after:
            P.on_state(state(stale=t > fresh_until_s + 1e-9), t)
        P.on_pose(pose(), t)
        P.step(t)
        if P.busy:
            P.command_done("ok")
        if P.machine.state == State.LANDING:
            return t
    raise AssertionError(f"never landed; states {[tr.to_state for tr in P.machine.history]}")


# -- link silent ----------------------------------------------------------------------------------------
def test_state_silence_counts_from_the_last_fresh_state_not_the_stale_mark() -> None:
    P = MissionPipeline(MissionConfig(), MissionSetup())
    assert P.state_silent_s(0.0) == math.inf  # nothing yet
    P.on_state(state(stale=False), 1.0)
    assert P.state_silent_s(1.0) == 0.0
    for k in range(1, 25):  # stale states (no datagram for drone_link's 0.35 s) every step after
        t = 1.0 + k * DT
        P.on_state(state(stale=True), t)
        assert P.state_silent_s(t) == pytest.approx(k * DT)
    P.on_state(state(stale=False), 3.45)  # the link is back
    assert P.state_silent_s(3.5) == pytest.approx(0.05)


def test_a_stalled_mission_does_not_count_its_own_stall_as_silence() -> None:
    """The mission's process froze for 3 s (the drone's states wait in its queue): that gap counts at most
    ``max_step_gap_s``, so the first step after the freeze does not land a drone whose link is fine."""
    P = MissionPipeline(MissionConfig(), MissionSetup(max_step_gap_s=0.5))
    for k in range(11):
        P.on_state(state(stale=False), k * DT)
        P.state_silent_s(k * DT)
    assert P.state_silent_s(1.0 + 3.0) == pytest.approx(0.5)
    # still silent after the freeze: counted on at the steps' pace, so a dead link still lands 1.5 s later
    for k in range(1, 16):
        silent = P.state_silent_s(4.0 + k * DT)
    assert silent == pytest.approx(2.0)


def test_the_observation_peek_does_not_advance_the_count() -> None:
    P = MissionPipeline(MissionConfig(), MissionSetup())
    P.on_state(state(stale=False), 0.0)
    assert P.observe(1.0, consume=False).state_silent_s == pytest.approx(0.5)  # capped: never counted yet
    assert P.state_silent_s(0.3) == pytest.approx(0.3)


def test_link_silent_lands_two_seconds_after_the_last_fresh_state_not_at_the_stale_mark() -> None:
    P = flying_pipeline(link_silence_s=2.0)
    t_land = run_until_landing(P, steps=100, fresh_until_s=1.0)
    # the first stale sample came at 1.1 s (the drone_link mark), the land at the first step 2 s after 1.0 s
    assert 1.0 + 2.0 - 1e-9 <= t_land <= 1.0 + 2.0 + DT + 1e-9
    last = P.machine.history[-1]
    assert last.to_state == State.LANDING
    assert "no fresh drone state for 2.0 s (limit 2 s)" in last.reason


def test_link_silent_also_when_drone_link_sends_nothing_at_all() -> None:
    P = flying_pipeline(link_silence_s=2.0)
    t_land = run_until_landing(P, steps=100, fresh_until_s=0.5, stale_after=False)
    assert 2.5 - 1e-9 <= t_land <= 2.5 + DT + 1e-9


def test_short_stale_stretches_never_land() -> None:
    """A state stale for 1.5 s in every 2 s (a congested link) never adds up to silence."""
    P = flying_pipeline(link_silence_s=2.0)
    for k in range(300):
        t = k * DT
        P.on_state(state(stale=(k % 20) >= 5), t)
        P.on_pose(pose(), t)
        P.step(t)
        if P.busy:
            P.command_done("ok")
        assert P.machine.state not in (State.LANDING, State.LANDED), P.machine.history[-1]


# -- tracking lost ----------------------------------------------------------------------------------------
def step_world(
    w: World, until_s: float, lost: bool, pose_known: bool = True, until_state: State | None = None
) -> list[tuple[float, State]]:
    """Steps of DT up to ``until_s`` (or ``until_state``); returns (t, state) after each."""
    out: list[tuple[float, State]] = []
    while w.t < until_s - 1e-9 and w.m.state != until_state:
        w.lost = lost
        o = w.obs()
        if not pose_known:
            o.position_m = None
        for a in w.m.step(o):
            if a.kind == "drone" and a.command is not None:
                w.apply(a.command)
            elif a.kind == "preflight":
                w.preflight = True
        out.append((w.t, w.m.state))
        w.t = round(w.t + DT, 9)
    return out


def out_exploring(**config: object) -> World:
    """The kinematic world of test_machine, stepped by DT until the drone is out exploring."""
    cfg = MissionConfig(explore=(Waypoint(3.0, 0.0, 1.4, 0.0),), return_path=(), **config)  # type: ignore[arg-type]
    w = World(MissionMachine(cfg))
    assert w.m.request(mission_pb2.MissionCommand.KIND_START, w.obs())[0]
    step_world(w, 60.0, lost=False, until_state=State.EXPLORE)
    assert w.m.state == State.EXPLORE
    return w


def test_lost_track_hovers_at_once_and_lands_in_place_after_the_reacquire_timeout() -> None:
    w = out_exploring(reacquire_timeout_s=8.0)
    t0 = w.t
    n = len(w.sent)
    trace = step_world(w, t0 + 9.0, lost=True, pose_known=False)  # no pose at all: nothing to fly home on
    assert trace[0] == (t0, State.HOVER_REACQUIRE)
    assert w.sent[n].kind == Kind.KIND_HOVER  # the hover went out on the step that saw the loss
    landed_at = next(t for t, s in trace if s == State.LANDING)
    assert all(s == State.HOVER_REACQUIRE for t, s in trace if t < landed_at)
    assert t0 + 8.0 < landed_at <= t0 + 8.0 + DT + 1e-9
    assert "not re-acquired within 8 s: land in place" in w.m.history[-1].reason
    assert {c.kind for c in w.sent[n:]} == {Kind.KIND_HOVER, Kind.KIND_LAND}


def test_a_track_back_just_before_the_timeout_resumes_the_mission() -> None:
    w = out_exploring(reacquire_timeout_s=8.0)
    t0 = w.t
    step_world(w, t0 + 7.9, lost=True, pose_known=False)
    assert w.m.state == State.HOVER_REACQUIRE
    step_world(w, t0 + 8.0, lost=False)
    assert w.m.state == State.EXPLORE and w.m.history[-1].reason == "tracking re-acquired"
    assert not any(t.to_state == State.LANDING for t in w.m.history)


def test_pose_older_than_pose_timeout_is_a_lost_track() -> None:
    P = MissionPipeline(MissionConfig(), MissionSetup(pose_timeout_s=1.0))
    P.on_state(state(stale=False), 0.0)
    P.on_pose(pose(), 0.0)
    assert not P.observe(0.95, consume=False).tracking_lost
    o = P.observe(1.0, consume=False)
    assert o.tracking_lost and o.position_m is None
    P.on_pose(pose(lost=True), 1.1)  # the tracker's own verdict
    assert P.observe(1.1, consume=False).tracking_lost
