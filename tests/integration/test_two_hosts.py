"""Two hosts over one link (issue 16, item 1): a rover host (``resight up --profile rover`` and the simulator
beside it) and a ground host (``resight up --profile ground``: map store, renderer, dashboard) in their own
network namespaces joined by a veth pair, the routers' link through the user-space proxy; a mission run
on the rover with ``resight mission run --json`` lands. See :mod:`resight_evals.two_hosts`."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from resight_evals.two_hosts import private_argv, private_namespaces_available

pytestmark = [pytest.mark.slow, pytest.mark.netns]

PROCEDURE = ["PREFLIGHT", "TAKEOFF", "LEAVE_ROVER", "APPROACH", "OVER_DECK", "DESCEND", "LANDING", "LANDED"]


def test_mission_lands_with_map_renderer_and_dashboard_on_the_ground_host(tmp_path: Path) -> None:
    why = private_namespaces_available()
    if why is not None:
        pytest.skip(why)
    argv = [sys.executable, "-m", "resight_evals.two_hosts", "--workdir", str(tmp_path), "--timeout", "120"]
    p = subprocess.run(private_argv(argv), capture_output=True, text=True, timeout=240)
    logs = {name: (tmp_path / f"{name}.log") for name in ("rover", "sim", "ground")}
    text = {name: path.read_text(errors="replace") if path.exists() else "" for name, path in logs.items()}
    tails = "\n".join(f"--- {name}\n{t[-2000:]}" for name, t in text.items())
    assert p.returncode == 0 and p.stdout.strip(), f"rc {p.returncode}\n{p.stderr[-3000:]}\n{tails}"
    out = json.loads(p.stdout)
    mission = out["mission"]
    assert mission is not None, f"no mission output: {out['mission_stderr']}\n{tails}"

    # the paper's procedure in order, ending on the deck (scored from the simulator's truth)
    states = [s["to"] for s in mission["states"]]
    first = {s: states.index(s) for s in PROCEDURE if s in states}
    assert list(first) == PROCEDURE and sorted(first.values()) == list(first.values()), states
    assert mission["final_state"] == "LANDED" and mission["landed"] is True, mission
    assert mission["landing_error_m"] is not None and mission["landing_error_m"] < 0.15, mission

    # each host ran its own profile: the heavy parts on the ground, nothing of them on the rover
    for svc in ("map_store", "renderer", "dashboard"):
        assert f"[{svc}]" in text["ground"] and f"[{svc}]" not in text["rover"], svc
    for svc in ("rover_sensing", "drone_link", "tracker", "mission"):
        assert f"[{svc}]" in text["rover"] and f"[{svc}]" not in text["ground"], svc
    assert "sim/0 started" in text["sim"]
    # the rover's router listens on its loopback only: the ground reached it through the proxy alone
    assert "router listening on tcp/127.0.0.1:7447" in text["rover"]
    assert "dashboard: http://127.0.0.1:8080/" in text["ground"]

    # what crossed the link, both ways: the rover's keyframes to the map store, renders and the map back
    link = out["link"]
    assert link["connections"] >= 1
    assert link["down_bytes"] > 100_000, link  # rover → ground
    assert link["up_bytes"] > 1_000_000, link  # ground → rover
    assert out["exit_codes"] == {"sim": 0, "rover": 0, "ground": 0}, out["exit_codes"]
