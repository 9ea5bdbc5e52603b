"""Start / stop a recording through the API with the real recorder (``resight record``) as a child."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from mcap.reader import make_reader
from resight.bus import keys
from resight.bus.node import Node
from resight.v1 import drone_pb2
from resight_dashboard.app import create_app
from resight_dashboard.recordings import recorder_installed
from resight_dashboard.settings import DashboardSettings
from resight_dashboard.testing import AUTH, TOKEN, drone_state


def test_recording_disabled_or_missing_is_a_clear_503(make_node: Callable[..., Node], tmp_path: Path) -> None:
    app = create_app(DashboardSettings(token=TOKEN, recorder=False), make_node(), recordings_dir=tmp_path)
    with TestClient(app) as c:
        r = c.post("/api/recordings/start", headers=AUTH)
        assert r.status_code == 503 and "disabled" in r.json()["detail"]
        assert c.post("/api/recordings/stop", headers=AUTH).status_code == 409
        assert c.get("/api/recordings").json()["status"]["enabled"] is False
        assert c.get("/api/recordings/..%2Fetc%2Fpasswd").status_code == 404


@pytest.mark.slow
@pytest.mark.skipif(not recorder_installed(), reason="resight_recorder is not installed")
def test_start_and_stop_a_real_recording(make_node: Callable[..., Node], tmp_path: Path) -> None:
    rec_dir = tmp_path / "recordings"
    app = create_app(DashboardSettings(token=TOKEN), make_node(), recordings_dir=rec_dir)
    pub = make_node().publisher(keys.drone_state("0"), drone_pb2.DroneState)
    with TestClient(app) as c:
        r = c.post("/api/recordings/start", headers={**AUTH, "X-Operator": "rec"}, json={"name": "flight1"})
        assert r.status_code == 200, r.text
        assert c.post("/api/recordings/start", headers=AUTH).status_code == 409  # one at a time
        deadline = time.monotonic() + 20
        while not (rec_dir / "flight1.mcap").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        t_end = time.monotonic() + 2.0
        n = 0
        while time.monotonic() < t_end:
            n += 1
            pub.put(drone_state(battery=50.0 + n % 10))
            time.sleep(0.05)
        r = c.post("/api/recordings/stop", headers=AUTH)
        assert r.status_code == 200, r.text
        assert r.json()["result"]["exit_code"] == 0
        listed = c.get("/api/recordings").json()["recordings"]
        assert [f["name"] for f in listed] == ["flight1.mcap"]
        got = c.get("/api/recordings/flight1.mcap")
        assert got.status_code == 200 and got.content[:5] == b"\x89MCAP"
    with open(rec_dir / "flight1.mcap", "rb") as f:
        msgs = [(ch.topic, m.data) for _, ch, m in make_reader(f).iter_messages()]
    states = [drone_pb2.DroneState.FromString(d) for t, d in msgs if t == keys.drone_state("0")]
    assert len(states) >= n // 2, (len(states), n)
    assert {s.battery_pct for s in states} <= {50.0 + k for k in range(10)}
