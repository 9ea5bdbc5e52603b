"""`resight eval landing --live`: seeded missions on the real multi-process stack (`resight up --profile
sim`), each from a world reset over the bus, scored from the simulator's truth (one mission here: the
chaos test flies three in a row on the same harness, each from a reset). Inside a private
network namespace (`unshare -rn`), so the stack's fixed ports cannot collide with anything."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

SEED = 0
# the paper's procedure (Fig. 9), in order
ORDER = ["PREFLIGHT", "TAKEOFF", "LEAVE_ROVER", "APPROACH", "OVER_DECK", "DESCEND", "LANDING"]
LOCKSTEP_KEYS = {"runs", "errors_m", "mean_m", "std_m", "max_m", "success_rate", "within_15cm", "on_guard", "per_run"}


@pytest.mark.skipif(shutil.which("unshare") is None, reason="needs unshare (util-linux)")
@pytest.mark.timeout(600)
def test_live_landing_eval(tmp_path: Path) -> None:
    resight = Path(sys.executable).parent / "resight"
    live = tmp_path / "live"  # the stack's run/data folders and its log, kept for a failure's diagnosis
    script = (
        f'ip link set lo up; exec "{resight}" eval landing --live --runs 1 --seed {SEED} --timeout 150 '
        f'--live-dir "{live}" --json'
    )
    env = dict(os.environ, TMPDIR=str(tmp_path))
    p = subprocess.run(["unshare", "-rn", "sh", "-c", script], env=env, capture_output=True, text=True, timeout=590)
    assert p.returncode == 0, f"rc {p.returncode}\n{p.stderr[-4000:]}"
    lines = [ln for ln in p.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1, p.stdout  # exactly one JSON object on stdout
    out = json.loads(lines[0])
    assert LOCKSTEP_KEYS | {"durations_s", "mode"} <= set(out)
    assert out["mode"] == "live" and out["runs"] == 1
    rows = out["per_run"]
    assert [r["seed"] for r in rows] == [SEED]
    assert len(out["durations_s"]) == 1 and all(d > 5.0 for d in out["durations_s"])
    assert "landing (live)" in p.stderr  # the progress bar
    for r in rows:
        assert {"seed", "landed", "landing_error_m", "final_state", "states", "duration_s"} <= set(r)
        states = [s["to"] for s in r["states"]]
        story = f"seed {r['seed']} (stack log {live}/stack.log): " + " → ".join(
            f"{s['to']} ({s['reason']})" for s in r["states"]
        )
        # a terminal state reached by the mission itself (not after the evaluation's timeout)
        assert r["final_state"] in ("LANDED", "FAILED", "ABORTED") and not r["timed_out"], story
        # the paper's procedure, every step, in order (as tests/integration/test_live_mission.py)
        for earlier, later in zip(ORDER, ORDER[1:], strict=False):
            assert earlier in states and later in states and states.index(earlier) < states.index(later), story
        assert r["landing_error_m"] is not None and r["landing_error_m"] >= 0.0  # scored from the truth
    landed = [r for r in rows if r["landed"]]
    assert out["success_rate"] == len(landed) / 1
    assert out["errors_m"] == [r["landing_error_m"] for r in landed]
    # the stack was stopped cleanly: SIGINT to the launcher, every service down, exit code 0
    assert out["stack_exit_code"] == 0
