"""Table I in the simulator: the per-unit biases reproduce the paper's single-action errors."""

from __future__ import annotations

import pytest
from resight_evals.table1_sim import MOVEMENTS, evaluate
from resight_sim.drone import TABLE_I_PCT
from resight_sim.world import World


@pytest.fixture(scope="module")
def world() -> World:
    return World.load(None, seed=0)


@pytest.mark.slow
def test_table1_statistics(world: World) -> None:
    result = evaluate(runs=6, seed=11, world=world)
    movements = result["movements"]
    assert isinstance(movements, list) and len(movements) == 14
    for m, (name, word, _, paper) in zip(movements, MOVEMENTS, strict=True):
        assert m["name"] == name and m["paper_pct"] == paper
        assert abs(m["raw_pct"] - paper) <= 2.0, m
        assert word in TABLE_I_PCT
    trans = [m["raw_pct"] for m in movements[:8]]
    yaw = [m["raw_pct"] for m in movements[8:]]
    assert 10.0 < min(trans) and max(trans) < 17.0 and 6.5 < min(yaw) and max(yaw) < 11.0
