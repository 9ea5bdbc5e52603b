"""`resight eval chaos` (the slim subset that runs in `make test`): the tracker, drone_link and the mission
service each get `kill -9` in a live mission (one mission each, in private namespaces of the command's
own); every mission still lands on the deck — the tracker's track taken over from its checkpoint, drone_link
learning from the motors that the drone flies, the mission resumed under its own id — with nothing else
crashing and no keyframe lost. (The full run, every service: `resight eval chaos --json`.)"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

SERVICES = ["tracker", "drone_link", "mission"]


@pytest.mark.timeout(900)
def test_every_kill_still_lands_on_the_deck(tmp_path: Path) -> None:
    from resight_evals.two_hosts import private_namespaces_available

    why = private_namespaces_available()
    if why is not None:
        pytest.skip(why)
    resight = Path(sys.executable).parent / "resight"
    live = tmp_path / "live"
    # missions without the exploration (out, back in front of the rover, onto the deck): the kill still
    # comes in flight, 8 s after the start
    argv = [str(resight), "eval", "chaos", "--services", ",".join(SERVICES), "--profile", "none"]
    argv += ["--kill-after", "8", "--live-dir", str(live), "--json"]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=880)
    lines = [ln for ln in p.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1, f"rc {p.returncode}\n{p.stdout[-2000:]}\n{p.stderr[-4000:]}"
    out = json.loads(lines[0])
    rows = out["runs"]
    assert [r["service"] for r in rows] == SERVICES
    for r in rows:
        story = f"{r['service']} (stack log {live}/stack.log): " + " → ".join(
            f"{s['to']} ({s['reason']})" for s in r["states"]
        )
        assert r["killed_in"] is not None, story  # killed while the drone flew
        assert r["back_s"] is not None, story  # its liveliness token came back
        assert r["landed"] and r["landing_error_m"] < 0.15, story
        assert r["other_exits"] == [] and r["tracebacks"] == [], story  # nothing else crashed
        # never without a pose for longer than the mission's re-acquire time while flying
        assert r["max_pose_gap_s"] is not None and r["max_pose_gap_s"] < 8.0, story
        assert r["keyframes_after"] >= r["keyframes_before"], story
    # the mission kill: the mission went on under its own id, its story one sequence
    mission = rows[SERVICES.index("mission")]
    states = [s["to"] for s in mission["states"]]
    assert states[0] == "PREFLIGHT" and states[-1] == "LANDED" and "APPROACH" in states and "DESCEND" in states
    assert out["all_landed"] and out["crashes"] == 0 and out["keyframes_lost"] == 0 and out["blind_flights"] == 0
    assert p.returncode == 0
