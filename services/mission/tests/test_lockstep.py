"""A short mission in lock-step with the simulator: the real cores (pre-flight scene matching, the
tracker's VO + rover detection + Kalman filter, drone_link's command planner) flying the simulated
Tello; the landing is scored from the simulator's truth."""

from __future__ import annotations

import numpy as np
import pytest
from resight_mission.harness import RunConfig, run_mission
from resight_mission.machine import State

pytestmark = pytest.mark.slow


def test_short_mission_lands_on_the_deck() -> None:
    r = run_mission(RunConfig(seed=3, profile="none", dt_s=1 / 10, rover_every=2))
    seq = [s["to"] for s in r.states]
    assert seq[:3] == [State.PREFLIGHT, State.TAKEOFF, State.LEAVE_ROVER]
    order = [State.APPROACH, State.OVER_DECK, State.DESCEND, State.LANDING, State.LANDED]
    assert [s for s in seq if s in order] == order
    assert r.preflight is not None and r.preflight.ok
    # the brute-force seat search recovers the seat the drone really sits on
    assert r.preflight.points_world.shape[0] >= 30
    assert r.seat_error_m < 0.02
    assert r.landed and not r.missed
    assert r.landing_error_m <= 0.15
    # the fused estimate followed the drone: error against truth over the whole flight
    err = np.array([np.linalg.norm(s.est_m - s.truth_m) for s in r.samples])
    assert np.median(err) < 0.08
