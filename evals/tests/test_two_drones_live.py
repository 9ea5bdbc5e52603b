"""Two drones on the live stack (issue 14): one rover, two simulated Tellos (127.0.0.1 and 127.0.0.2), the
mission service flying both with the deck shared. Drone 0 flies from the deck and lands on it, PARKs at its
waiting place; drone 1 takes off from its waiting place (its pre-flight from there, the tracker's hand-over
from its pose), lands on the deck, then flies its own mission from the deck and lands on it. Both within
15 cm of the deck's centre, scored from the simulator's truth. In a private network namespace (``unshare
-rn``): the stack's fixed ports cannot collide with anything. Profile ``none`` (no exploration) keeps the
sequence short; the CPU each service took is reported from the heartbeats."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow


@pytest.mark.skipif(shutil.which("unshare") is None, reason="needs unshare (util-linux)")
@pytest.mark.timeout(600)
def test_two_drones_take_turns_on_the_live_stack(tmp_path: Path) -> None:
    resight = Path(sys.executable).parent / "resight"
    live = tmp_path / "live"
    script = (
        f'ip link set lo up; exec "{resight}" eval landing --live --drones 2 --runs 1 --seed 0 --profile none '
        f'--timeout 150 --live-dir "{live}" --json'
    )
    env = dict(os.environ, TMPDIR=str(tmp_path))
    p = subprocess.run(["unshare", "-rn", "sh", "-c", script], env=env, capture_output=True, text=True, timeout=590)
    assert p.returncode == 0, f"rc {p.returncode}\n{p.stderr[-4000:]}"
    lines = [ln for ln in p.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1, p.stdout
    out = json.loads(lines[0])
    assert out["mode"] == "live" and out["drones"] == 2 and out["runs"] == 1
    seq = out["sequences"][0]
    d0, d1 = seq["drones"]
    story = f"(stack log {seq.get('stack_log')}): " + json.dumps(seq["drones"], default=str)[:3000]
    assert [d0["id"], d1["id"]] == ["0", "1"]
    assert {"id", "landed", "landing_error_m", "states", "duration_s"} <= set(d0) & set(d1)
    assert d0["landed"] and d0["parked"]["parked"], story
    # drone 1 took off from the floor (its pre-flight from its waiting place), came to the deck, then flew
    # its own mission from the deck
    reasons = [s["reason"] for s in d1["states"]]
    assert any(r.startswith("airborne from the floor") for r in reasons), story
    assert d1["to_deck"]["landed"] and d1["landed"], story
    assert [s["to"] for s in d1["states"]].count("LANDED") == 2, story
    errs = out["errors_m"][0]
    assert len(errs) == 2 and all(e is not None and 0.0 <= e <= 0.15 for e in errs), story
    assert out["both_within_15cm"] == 1.0
    # what two video streams and two tracks cost: every service's CPU from its heartbeats
    assert {"sim", "drone_link", "tracker", "mission"} <= set(seq["cpu_pct"]), seq["cpu_pct"]
    assert seq["stack_exit_code"] == 0
