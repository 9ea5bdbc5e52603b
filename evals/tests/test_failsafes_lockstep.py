"""Every failsafe in lock-step with the simulator: the fault is injected into the real cores' loop
(the drone's link goes silent, the tracker's uncertainty blows up, the battery drops, the operator
aborts) and the outcome is read from the simulator's truth, not from the machine's belief."""

from __future__ import annotations

import re

import numpy as np
import pytest
from resight_evals.harness import LockstepMission, RunConfig, RunResult
from resight_mission.machine import State

pytestmark = pytest.mark.slow


def fly(
    inject: tuple[tuple[float, str], ...], profile: str = "none", max_sim_s: float = 240.0
) -> tuple[LockstepMission, RunResult]:
    m = LockstepMission(
        RunConfig(seed=6, profile=profile, dt_s=1 / 10, rover_every=2, inject=inject, max_sim_s=max_sim_s)
    )
    return m, m.run()


def transitions(r: RunResult) -> list[tuple[str, str, str]]:
    return [(str(s["from"]), str(s["to"]), str(s["reason"])) for s in r.states]


def test_tracking_lost_hovers_and_reacquires_then_battery_low_returns_and_lands_on_the_deck() -> None:
    m, r = fly(((7.0, "lose_tracking"), (10.0, "battery_low")), profile="short")
    tr = transitions(r)
    lost = [t for t in tr if t[1] == State.HOVER_REACQUIRE]
    assert lost and "tracking lost" in lost[0][2]
    back = [t for t in tr if t[0] == State.HOVER_REACQUIRE and t[2] == "tracking re-acquired"]
    assert back, tr
    low = [t for t in tr if "battery low" in t[2]]
    assert low and low[0][1] == State.RETURN and re.search(r"battery low \((19|20) % < 25 %\)", low[0][2]), low
    assert not any(t[1] == State.CAPTURE for t in tr if tr.index(t) > tr.index(low[0]))
    assert r.landed and not r.missed and r.landing_error_m <= 0.15  # on the deck, from the truth


def test_link_silent_lands_in_place() -> None:
    m, r = fly(((7.0, "link_silent"),))
    tr = transitions(r)
    silent = [t for t in tr if "drone link silent" in t[2]]
    assert silent and silent[0][1] == State.LANDING
    assert tr[-1][1] == State.LANDED
    d = m.sim.drone(m.drone_id)
    assert not d.flying
    # in place: it came down where it was when the link went quiet — off the deck, on the floor
    assert r.missed and d.T_world_body[2, 3] < 0.1


def test_operator_hover_holds_position_then_operator_land_lands_in_place() -> None:
    held: list[np.ndarray] = []

    def watch(mm: LockstepMission) -> None:
        if mm.machine.state == State.HOVERING:
            held.append(mm.sim.drone(mm.drone_id).T_world_body[:3, 3].copy())

    m = LockstepMission(
        RunConfig(
            seed=6,
            profile="none",
            dt_s=1 / 10,
            rover_every=2,
            inject=((7.0, "operator_hover"), (12.0, "operator_land")),
        )
    )
    r = m.run(watch)
    tr = transitions(r)
    hover = [t for t in tr if t[1] == State.HOVERING]
    assert hover and "hover in place" in hover[0][2]
    land = [t for t in tr if "operator abort: land in place" in t[2]]
    assert land and land[0][0] == State.HOVERING and land[0][1] == State.LANDING
    assert tr[-1][1] == State.LANDED and not m.sim.drone(m.drone_id).flying
    # while HOVERING (after the motion in flight ended) the drone held still and stayed airborne
    assert len(held) > 20
    late = np.array(held[len(held) // 2 :])
    assert float(np.max(np.linalg.norm(late - late[0], axis=1))) < 0.1
    assert float(late[:, 2].min()) > 0.5


def test_operator_emergency_stops_the_motors() -> None:
    m, r = fly(((7.0, "operator_emergency"),))
    tr = transitions(r)
    assert tr[-1][1] == State.ABORTED and "emergency" in tr[-1][2]
    d = m.sim.drone(m.drone_id)
    assert not d.flying and d.T_world_body[2, 3] < 0.1  # fell: motors off, on the floor
