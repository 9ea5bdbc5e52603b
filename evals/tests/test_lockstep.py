"""A short mission in lock-step with the simulator: the real cores (pre-flight scene matching, the
tracker's VO + rover detection + Kalman filter, drone_link's command planner) flying the simulated
Tello; the landing is scored from the simulator's truth."""

from __future__ import annotations

import numpy as np
import pytest
from resight_evals.harness import RunConfig, run_mission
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


def test_rover_drives_on_while_the_drone_is_away_and_the_drone_lands_on_it_there() -> None:
    """III.C: the rover moves while the drone carries out its mission; the drone comes back to the
    deck where the rover's odometry says it now is."""
    from resight_evals.harness import LockstepMission
    from resight_mission.machine import mission_config

    cfg = RunConfig(
        seed=4, profile="short", dt_s=1 / 10, rover_every=2, mission=mission_config("short", rover_drive_m=0.4)
    )
    m = LockstepMission(cfg)
    start = m.sim.rover.T_world_base[:3, 3].copy()
    r = m.run()
    moved = float(np.linalg.norm(m.sim.rover.T_world_base[:3, 3] - start))
    assert moved == pytest.approx(0.4, abs=0.03)  # the base drove (truth; odometry has a 2 % scale error)
    explore = next(s for s in r.states if s["to"] == State.EXPLORE)
    assert "rover drives on 0.40 m" in str(explore["reason"])
    # the rover's detector threw its background away while its camera moved, then saw the drone again
    assert m.detector_rebases > 0 and any(s.rover_used for s in r.samples if s.state == State.APPROACH)
    assert r.landed and not r.missed
    assert r.landing_error_m <= 0.15
