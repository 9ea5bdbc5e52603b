"""One live mission across processes: `resight up --profile sim` (router + every service as its own OS
process, djitellopy talking to the emulated Tello over UDP, the rover base over a pty) and
`resight mission run --json` against it, inside a private network namespace so the fixed ports of
the Tello protocol (8889/8890/11111) and of the stack cannot collide with anything else."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

SCRIPT = r"""
set -u
ip link set lo up
export RESIGHT_RUN_DIR="$WORK/run" RESIGHT_DATA_DIR="$WORK/data" RESIGHT_MISSION_PROFILE=none
"$BIN/resight" up --profile sim > "$WORK/up.log" 2>&1 &
UP=$!
# the command itself waits for the stack: asked again while the mission service is not up or refuses
# (no map yet, no drone video yet), each reason said once on stderr
"$BIN/resight" mission run --json --timeout 240 --wait-ready 150 > "$WORK/mission.json" 2> "$WORK/mission.err"
RC=$?
kill -INT $UP; wait $UP
exit $RC
"""


@pytest.mark.skipif(shutil.which("unshare") is None, reason="needs unshare (util-linux)")
def test_live_mission_across_processes(tmp_path: Path) -> None:
    env = dict(os.environ, WORK=str(tmp_path), BIN=str(Path(sys.executable).parent))
    p = subprocess.run(["unshare", "-rn", "sh", "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600)
    up_log = (tmp_path / "up.log").read_text() if (tmp_path / "up.log").exists() else ""
    text = (tmp_path / "mission.json").read_text() if (tmp_path / "mission.json").exists() else ""
    err = (tmp_path / "mission.err").read_text() if (tmp_path / "mission.err").exists() else ""
    assert text.strip(), f"no mission output (rc {p.returncode}): {err[-1500:]}\nstack log tail:\n{up_log[-3000:]}"
    out = json.loads(text)
    states = [s["to"] for s in out["states"]]
    # the paper's procedure, in order, ending with the drone on the ground
    for earlier, later in zip(
        ["PREFLIGHT", "TAKEOFF", "LEAVE_ROVER", "APPROACH", "OVER_DECK", "DESCEND"],
        ["TAKEOFF", "LEAVE_ROVER", "APPROACH", "OVER_DECK", "DESCEND", "LANDING"],
        strict=True,
    ):
        assert earlier in states and later in states and states.index(earlier) < states.index(later), states
    assert out["final_state"] == "LANDED", out
    assert out["landing_error_m"] is not None  # scored from the simulator's truth
    print(f"landing error {100 * out['landing_error_m']:.2f} cm")  # noqa: T201 (shown with -s; kept in the log)
    # on the deck (30 x 30 cm: within 15 cm of its centre), not just somewhere on the ground
    assert out["landing_error_m"] < 0.15, out
    assert out["duration_s"] > 5.0
    # every service came up and the stack stopped cleanly
    for svc in ("sim", "rover_sensing", "map_store", "renderer", "drone_link", "tracker", "mission", "dashboard"):
        assert f"[{svc}]" in up_log, f"{svc} never logged"
    assert "dashboard: http://127.0.0.1:" in up_log
