"""Ready means ready on the dashboard: what a mission still waits for (GET /api/ready, the header's pill)
and a start that waits for the stack's inputs (``wait_ready_s``) instead of failing at once."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from resight import readiness
from resight.bus import keys
from resight.bus.node import Node
from resight.runtime import Heartbeat
from resight.testing.bus import wait_until
from resight.v1 import common_pb2, drone_pb2, map_pb2, mission_pb2, rover_pb2
from resight_dashboard.app import create_app
from resight_dashboard.settings import DashboardSettings
from resight_dashboard.testing import AUTH, TOKEN


@pytest.fixture
def client(make_node: Callable[..., Node], tmp_path: Path) -> Iterator[TestClient]:
    app = create_app(
        DashboardSettings(token=TOKEN, command_timeout_s=2.0), make_node(), recordings_dir=tmp_path / "rec"
    )
    with TestClient(app) as c:
        yield c


def test_the_ready_view_names_what_is_missing_until_it_all_arrived(
    client: TestClient, make_node: Callable[..., Node]
) -> None:
    first = client.get("/api/ready").json()["drones"]["0"]
    assert first["ready"] is False and "map stats (no map store heard)" in first["waiting_for"]
    assert "service mission" in first["waiting_for"]
    beats = [Heartbeat(make_node(), s, "0", period_s=0.2) for s in readiness.MISSION_SERVICES]
    for b in beats:
        b.start()
    link = next(b for b in beats if b.service == "drone_link")
    video = link.node.publisher(keys.drone_video("0"), drone_pb2.DroneVideoFrame)
    pub = make_node()
    stats = pub.publisher(keys.MAP_STATS, map_pb2.MapStats)
    state = pub.publisher(keys.drone_state("0"), drone_pb2.DroneState)
    rover = pub.publisher(keys.rover_pose("0"), rover_pb2.RoverPose)
    try:
        # the map is empty: that is what it waits for once everything else is in
        def waiting() -> list[str]:
            video.put(drone_pb2.DroneVideoFrame(header=common_pb2.Header(stamp_ns=1)))
            stats.put(map_pb2.MapStats(points=0))
            state.put(drone_pb2.DroneState(drone_id="0", battery_pct=90, flying=False))
            rover.put(rover_pb2.RoverPose(rover_id="0"))
            return list(client.get("/api/ready").json()["drones"]["0"]["waiting_for"])

        assert wait_until(lambda: waiting() == ["map points (the map is empty)"], 10.0), waiting()
        stats.put(map_pb2.MapStats(points=4321))
        assert wait_until(lambda: client.get("/api/ready").json()["drones"]["0"]["ready"], 5.0)
        r = client.get("/api/ready").json()["drones"]["0"]
        assert r == {"ready": True, "waiting_for": [], "summary": "ready for a mission"}
    finally:
        for b in beats:
            b.close()


def _mission(node: Node, answers: list[str]) -> list[mission_pb2.MissionCommand]:
    """A mission service refusing with ``answers`` in turn ("" = accept), then accepting."""
    seen: list[mission_pb2.MissionCommand] = []
    lock = threading.Lock()

    def handler(cmd: mission_pb2.MissionCommand, _key: str) -> mission_pb2.MissionCommandAck:
        with lock:
            why = answers[len(seen)] if len(seen) < len(answers) else ""
            seen.append(cmd)
        return mission_pb2.MissionCommandAck(
            request_id=cmd.request_id, accepted=not why, error=why, mission_id="" if why else "m7"
        )

    node.queryable(keys.MISSION_CMD, mission_pb2.MissionCommand, handler)
    return seen


def _wait_routed(client: TestClient, key: str) -> None:
    dash_node: Node = client.app.state.dash.node  # type: ignore[attr-defined]
    querier = dash_node.session.declare_querier(dash_node.key(key))
    try:
        assert wait_until(lambda: querier.matching_status.matching, 5.0)
    finally:
        querier.undeclare()


def test_a_start_waits_for_the_stacks_inputs_then_is_taken(client: TestClient, make_node: Callable[..., Node]) -> None:
    seen = _mission(
        make_node(),
        [
            "no map yet: the rover has not reconstructed anything",
            "no drone video frame yet: the pre-flight needs the drone's camera",
        ],
    )
    _wait_routed(client, keys.MISSION_CMD)
    r = client.post("/api/mission/start", headers=AUTH, json={"drone_ids": ["0"], "wait_ready_s": 30})
    assert r.status_code == 200, r.text
    assert r.json()["detail"] == "accepted (mission m7)"
    assert len(seen) == 3 and len({c.request_id for c in seen}) == 1  # the same request, asked again
    assert seen[0].header.stamp_ns < seen[1].header.stamp_ns < seen[2].header.stamp_ns


def test_a_start_without_waiting_or_refused_for_another_reason_answers_at_once(
    client: TestClient, make_node: Callable[..., Node]
) -> None:
    seen = _mission(
        make_node(), ["no map yet: the rover has not reconstructed anything", "drone is flying, not on the deck"]
    )
    _wait_routed(client, keys.MISSION_CMD)
    r = client.post("/api/mission/start", headers=AUTH, json={"drone_ids": ["0"]})
    assert r.status_code == 409 and r.json()["detail"].startswith("no map yet") and len(seen) == 1
    # waiting, the second answer is no missing input: refused at once, not after the 30 s
    r = client.post("/api/mission/start", headers=AUTH, json={"drone_ids": ["0"], "wait_ready_s": 30})
    assert r.status_code == 409 and r.json()["detail"] == "drone is flying, not on the deck" and len(seen) == 2


def test_not_ready_refusals_are_the_missions_input_refusals() -> None:
    assert readiness.not_ready("no map yet: the rover has not reconstructed anything")
    assert readiness.not_ready("no drone video frame: drone_link: nobody answers on resight/drone/0/video/latest")
    assert readiness.not_ready("drone link silent: no fresh drone state")
    assert not readiness.not_ready("drone is flying, not on the deck")
    assert not readiness.not_ready("the deck is taken by drone 1: PARK it first")
