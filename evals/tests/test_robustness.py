"""resight eval robustness: the matrix's rows, its summary of runs, its table and figure (the runs themselves
are the lock-step landing mission, tested by test_lockstep.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
from resight_evals import all as eval_all
from resight_evals import robustness
from resight_sim.conditions import CONDITIONS


def _row(seed: int, cond: str, err: float | None, landed: bool = True) -> dict[str, object]:
    return {"seed": seed, "condition": cond, "landed": landed, "missed": not landed, "landing_error_m": err}


def test_rows_each_condition_alone_then_all() -> None:
    rows = robustness.rows("harder")
    assert [n for n, _ in rows] == ["none", *CONDITIONS, "all"] == list(robustness.ROWS_NAMES)
    assert rows[0][1] == {}
    for name, strengths in rows[1:-1]:
        assert strengths == {name: "harder"}
    assert rows[-1][1] == dict.fromkeys(CONDITIONS, "harder")


def test_summary_counts_misses_as_failures() -> None:
    per_run = [
        _row(0, "none", 0.01),
        _row(1, "none", 0.03),
        _row(0, "gusts", 0.02),
        _row(1, "gusts", None, landed=False),
    ]
    res = robustness.summarise(per_run, "nominal", ["none", "gusts"], 2, 0)
    none, gusts = res["conditions"]
    assert (none["strength"], none["runs"], none["success_rate"]) == ("off", 2, 1.0)
    assert none["mean_m"] == pytest.approx(0.02) and none["max_m"] == pytest.approx(0.03)
    assert (gusts["strength"], gusts["runs"], gusts["success_rate"]) == ("nominal", 2, 0.5)
    assert gusts["mean_m"] == pytest.approx(0.02) and gusts["seeds"] == [0, 1]


def test_bad_arguments_are_named() -> None:
    with pytest.raises(ValueError, match="--runs"):
        robustness.evaluate(0, 0, "nominal")
    with pytest.raises(ValueError, match="--strength"):
        robustness.evaluate(1, 0, "brutal")
    with pytest.raises(ValueError, match="unknown wind"):
        robustness.evaluate(1, 0, "nominal", only=["wind"])


def test_table_and_figure_in_the_report(tmp_path: Path) -> None:
    per_run = [_row(0, "none", 0.012), _row(0, "all", 0.051), _row(1, "all", None, landed=False)]
    res = robustness.summarise(per_run, "nominal", ["none", "all"], 2, 0)
    robustness.figure(res, tmp_path / "robustness.png")
    assert (tmp_path / "robustness.png").stat().st_size > 5000
    text = "\n".join(eval_all._report({"robustness": res}, [], "robustness.png"))
    assert "| none | off | 1 | 100 % | 1.2 cm | 1.2 cm |" in text
    assert "| all | nominal | 2 | 50 % | 5.1 cm | 5.1 cm |" in text
    assert "![robustness.png](robustness.png)" in text


def test_a_run_that_raises_is_a_failed_landing(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    def fake(seed: int, name: str, strengths: dict[str, str], profile: str = "short") -> dict[str, object]:
        if name == "gusts" and seed == 1:
            raise RuntimeError("the mission crashed")
        return _row(seed, name, 0.01 * (seed + 1))

    monkeypatch.setattr(robustness, "one_run", fake)
    res = robustness.evaluate(2, 0, "nominal", only=["none", "gusts"], checkpoint=tmp_path / "c.json")
    gusts = res["conditions"][1]
    assert (gusts["runs"], gusts["success_rate"], gusts["mean_m"]) == (2, 0.5, 0.01)
    assert "the mission crashed" in next(r["error"] for r in res["per_run"] if "error" in r)
    assert (tmp_path / "c.json").read_text().startswith('{"conditions"')
