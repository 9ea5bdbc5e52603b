"""Two drones take turns on one rover (the paper's future work), in lock-step: drone 0 flies from
the deck and lands back on it, clears the deck; drone 1 takes off from the floor beside the rover,
lands on the deck, then flies its own mission from the deck and lands on it again. Every landing
is scored from the simulator's truth."""

from __future__ import annotations

import pytest
from resight_evals.harness import run_two_drones

pytestmark = pytest.mark.slow


def test_two_drones_take_turns_on_one_deck() -> None:
    r = run_two_drones(seed=0, profile="none", dt_s=1 / 10)
    d0, d1a, d1 = r["drone0"], r["drone1_to_deck"], r["drone1"]
    assert isinstance(d0, dict) and d0["landed"] and d0["final_state"] == "LANDED"
    assert r["drone0_parked"]  # it took off again and landed on the floor, off the deck
    assert isinstance(d1a, dict) and d1a["landed"], d1a  # from the floor onto the deck
    assert isinstance(d1, dict) and d1["landed"], d1  # and its own mission from the deck
    errs = r["errors_m"]
    assert isinstance(errs, list) and len(errs) == 2
    assert all(0.0 <= e <= 0.15 for e in errs), errs
    assert r["both_within_15cm"]
