"""resight eval all: each experiment runs as its own `python -m resight.cli` process and its JSON
lands in the report; a saved result can be reused."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest
from resight_evals import all as eval_all


@pytest.mark.slow
def test_an_experiment_runs_as_its_own_process() -> None:
    out = eval_all._experiment(["eval", "scene-matching", "--seeds", "1"], 600)
    assert "error" not in out, out
    assert out["generated"]["inliers"] > out["raw_view"]["inliers"]
    assert out["wall_s"] > 0


def test_report_from_reused_results(tmp_path: Path) -> None:
    landing = {
        "runs": 50,
        "errors_m": [0.01, 0.02],
        "mean_m": 0.015,
        "std_m": 0.005,
        "max_m": 0.02,
        "success_rate": 1.0,
        "per_run": [],
    }
    f = tmp_path / "landing.json"
    f.write_text(json.dumps(landing))
    assert eval_all._reused(f)["mean_m"] == 0.015
    assert "cannot read" in eval_all._reused(tmp_path / "missing.json")["error"]
    two = {
        "runs": 1,
        "per_run": [
            {
                "seed": 0,
                "drone0": {"landed": True, "landing_error_m": 0.012},
                "drone1_to_deck": {"landed": True, "landing_error_m": 0.02},
                "drone1": {"landed": False, "landing_error_m": None},
                "both_within_15cm": False,
            }
        ],
    }
    live = {"runs": 20, "mean_m": 0.025, "std_m": 0.01, "max_m": 0.04, "success_rate": 0.95, "mode": "live"}
    lines = eval_all._report(
        {"landing": {**landing, "reused_from": str(f)}, "landing_live": live, "two_drones": two}, []
    )
    text = "\n".join(lines)
    assert "| resight, lock-step | 50 | 1.5 cm | 0.5 cm | 2.0 cm | 100 % |" in text
    assert "| resight, live stack | 20 | 2.5 cm | 1.0 cm | 4.0 cm | 95 % |" in text
    assert "the means differ by 1.0 cm" in text
    assert "| 0 | 1.2 cm | 2.0 cm | missed | no |" in text
    assert f"landing from `{f}`" in text


def test_reuse_names_must_be_experiments(tmp_path: Path) -> None:
    args = argparse.Namespace(
        out=tmp_path,
        landing_runs=1,
        table1_runs=1,
        jobs=1,
        sequence=None,
        two_drone_runs=0,
        live_runs=0,
        reuse=["nope=x"],
        json=True,
    )
    with pytest.raises(SystemExit, match="expected NAME=FILE with NAME one of"):
        eval_all.run(args)
