"""The HTTP API against a real Zenoh router: real frames published by the test, real queryables."""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from resight.bus import keys
from resight.bus.node import Node
from resight.settings import EnvSettings
from resight.testing.bus import wait_until
from resight.v1 import drone_pb2, mission_pb2, rover_pb2, tracker_pb2
from resight_dashboard import imaging
from resight_dashboard.app import create_app
from resight_dashboard.bridge import parse_frame
from resight_dashboard.settings import DashboardSettings, UnsafeSettings
from resight_dashboard.testing import AUTH, TOKEN, drone_state, rgbd_frame, tracked_pose

MakeClient = Callable[..., tuple[TestClient, Node]]


@pytest.fixture
def make_client(make_node: Callable[..., Node], tmp_path: Path) -> Iterator[MakeClient]:
    stack: list[TestClient] = []

    def make(**overrides: Any) -> tuple[TestClient, Node]:
        settings = DashboardSettings(
            token=TOKEN, **{"command_timeout_s": 1.0, "drone_command_timeout_s": 1.0, **overrides}
        )
        app = create_app(settings, make_node(), recordings_dir=tmp_path / "recordings")
        client = TestClient(app)
        client.__enter__()
        stack.append(client)
        return client, make_node()

    yield make
    for c in reversed(stack):
        c.__exit__(None, None, None)


def _decode_jpeg(data: bytes) -> np.ndarray[Any, Any]:
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None, "not a JPEG"
    return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))


def test_rover_frames_become_jpegs_with_the_right_content(make_client: MakeClient) -> None:
    client, pub_node = make_client()
    pub = pub_node.publisher(keys.rover_preview("0"), rover_pb2.RgbdFrame)
    assert client.get("/api/rovers/0/color.jpg").status_code == 404  # nothing yet, says which key
    assert "no data on" in client.get("/api/rovers/0/color.jpg").json()["detail"]
    seq = iter(range(1, 10_000))

    def got_frame() -> bool:
        pub.put(rgbd_frame(next(seq)))
        return all(client.get(f"/api/rovers/0/{s}.jpg").status_code == 200 for s in ("color", "depth"))

    assert wait_until(got_frame, 10.0)
    r = client.get("/api/rovers/0/color.jpg")
    assert r.headers["content-type"] == "image/jpeg"
    img = _decode_jpeg(r.content)
    assert img.shape == (240, 320, 3)
    left, right = img[:, 10:150].reshape(-1, 3).mean(0), img[:, 170:310].reshape(-1, 3).mean(0)
    assert left[0] > 180 and left[2] < 60, left  # red half
    assert right[2] > 190 and right[0] < 60, right  # blue half

    depth = _decode_jpeg(client.get("/api/rovers/0/depth.jpg").content)
    lut = cv2.cvtColor(
        cv2.applyColorMap(np.arange(256, dtype=np.uint8).reshape(1, -1), cv2.COLORMAP_TURBO),
        cv2.COLOR_BGR2RGB,
    )[0].astype(float)
    near = depth[100:200, 20:140].reshape(-1, 3).mean(0)  # 1 m of 6 m
    far = depth[100:200, 180:300].reshape(-1, 3).mean(0)  # 3 m of 6 m
    hole = depth[5:50, 5:70].reshape(-1, 3).mean(0)
    assert np.abs(near - lut[round(255 / 6)]).max() < 25, near
    assert np.abs(far - lut[round(255 * 3 / 6)]).max() < 25, far
    assert hole.max() < 20, hole

    # A newer frame replaces the old one.
    first_seq = int(r.headers["x-seq"])
    assert wait_until(
        lambda: (
            pub.put(rgbd_frame(next(seq))),
            int(client.get("/api/rovers/0/color.jpg").headers["x-seq"]) > first_seq,
        )[1],
        5.0,
    )


def test_telemetry_state_and_covariance_ellipse(make_client: MakeClient) -> None:
    client, pub_node = make_client()
    st = pub_node.publisher(keys.drone_state("0"), drone_pb2.DroneState)
    tp = pub_node.publisher(keys.drone_pose("0"), tracker_pb2.TrackedPose)

    def both() -> bool:
        st.put(drone_state(battery=64.0))
        tp.put(tracked_pose(x=2.0, y=-1.0))
        t = client.get("/api/state").json()["telemetry"]
        return "drone/0/state" in t and "drone/0/pose" in t

    assert wait_until(both, 10.0)
    t = client.get("/api/state").json()
    assert t["telemetry"]["drone/0/state"]["battery_pct"] == 64.0
    assert t["telemetry"]["drone/0/state"]["tof_m"] == pytest.approx(1.31)
    e = t["telemetry"]["drone/0/pose"]["ellipse_95"]
    assert e["a_m"] == pytest.approx(0.2 * imaging.SIGMA_95_2D, abs=1e-4)
    assert e["b_m"] == pytest.approx(0.1 * imaging.SIGMA_95_2D, abs=1e-4)
    assert e["angle_rad"] == pytest.approx(math.radians(30), abs=1e-4)
    assert wait_until(
        lambda: [2.0, -1.0] in client.get("/api/state").json()["trajectories"].get("drone/0/estimate", []),
        3.0,
    )


def test_controls_refuse_without_or_with_a_wrong_token(make_client: MakeClient) -> None:
    client, _ = make_client()
    r = client.post("/api/drones/0/land")
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    r = client.post("/api/drones/0/emergency", headers={"Authorization": "Bearer not-the-token"})
    assert r.status_code == 401 and r.json()["detail"] == "wrong bearer token"
    r = client.post("/api/rovers/0/drive", json={"linear_mps": "junk"}, headers={"Authorization": "Basic abc"})
    assert r.status_code == 401  # auth is checked before the body
    audit = client.get("/api/audit").json()
    assert [a["outcome"] for a in audit][:2] == ["refused: no bearer token", "refused: wrong token"]


def _answer(
    node: Node,
    key: str,
    req_type: type[Any],
    reply: Callable[[Any], Any],
    seen: list[Any],
    delay_s: float = 0.0,
) -> None:
    def handler(req: Any, _key: str) -> Any:
        seen.append(req)
        if delay_s:
            time.sleep(delay_s)
        return reply(req)

    node.queryable(key, req_type, handler)


def _wait_queryable(svc: Node, client: TestClient, key: str) -> None:
    """Wait until the dashboard's session routes queries on ``key`` to the test's queryable."""
    dash_node: Node = client.app.state.dash.node  # type: ignore[attr-defined]
    querier = dash_node.session.declare_querier(dash_node.key(key))
    try:
        assert wait_until(lambda: querier.matching_status.matching, 5.0)
    finally:
        querier.undeclare()


def test_land_and_emergency_reach_the_drone_queryable(make_client: MakeClient) -> None:
    client, svc = make_client()
    seen: list[drone_pb2.DroneCommand] = []

    def ack(cmd: drone_pb2.DroneCommand) -> drone_pb2.DroneCommandAck:
        outcome = (
            drone_pb2.DroneCommandAck.OUTCOME_OK
            if cmd.kind == drone_pb2.DroneCommand.KIND_LAND
            else drone_pb2.DroneCommandAck.OUTCOME_REJECTED
        )
        return drone_pb2.DroneCommandAck(
            drone_id=cmd.drone_id,
            request_id=cmd.request_id,
            kind=cmd.kind,
            outcome=outcome,
            error="" if outcome == 1 else "not flying",
            sent="land",
        )

    _answer(svc, keys.drone_cmd("0"), drone_pb2.DroneCommand, ack, seen)
    r = client.post("/api/drones/0/land", headers={**AUTH, "X-Operator": "alice"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["ok"] is True and body["operator"] == "alice" and body["ack"]["sent"] == "land"
    assert seen[-1].kind == drone_pb2.DroneCommand.KIND_LAND and seen[-1].operator == "alice"
    assert seen[-1].request_id == body["request_id"] and seen[-1].drone_id == "0"

    r = client.post("/api/drones/0/emergency", headers=AUTH)
    assert r.status_code == 409
    assert r.json()["ok"] is False and r.json()["detail"] == "not flying"
    assert seen[-1].kind == drone_pb2.DroneCommand.KIND_EMERGENCY

    audit = client.get("/api/audit").json()
    assert audit[-2]["operator"] == "alice" and audit[-2]["action"] == "drone.land"
    assert audit[-2]["outcome"].startswith("accepted")
    assert audit[-1]["action"] == "drone.emergency" and audit[-1]["outcome"] == "refused: not flying"


def test_drive_and_mission_reach_their_queryables(make_client: MakeClient) -> None:
    client, svc = make_client()
    drives: list[rover_pb2.RoverCommand] = []
    missions: list[mission_pb2.MissionCommand] = []
    _answer(
        svc,
        keys.rover_cmd("0"),
        rover_pb2.RoverCommand,
        lambda c: rover_pb2.RoverCommandAck(rover_id=c.rover_id, request_id=c.request_id, accepted=True),
        drives,
    )
    _answer(
        svc,
        keys.MISSION_CMD,
        mission_pb2.MissionCommand,
        lambda c: mission_pb2.MissionCommandAck(request_id=c.request_id, accepted=True, mission_id="m1"),
        missions,
    )
    r = client.post(
        "/api/rovers/0/drive", headers=AUTH, json={"linear_mps": 0.25, "angular_radps": -0.5, "duration_s": 2}
    )
    assert r.status_code == 200, r.text
    assert (drives[-1].linear_mps, drives[-1].angular_radps, drives[-1].duration_s) == (0.25, -0.5, 2.0)
    r = client.post("/api/mission/start", headers=AUTH, json={"drone_ids": ["0"], "rover_id": "0"})
    assert r.status_code == 200 and r.json()["detail"] == "accepted (mission m1)"
    assert missions[-1].kind == mission_pb2.MissionCommand.KIND_START and list(missions[-1].drone_ids) == ["0"]
    r = client.post("/api/mission/abort", headers=AUTH, json={"mode": "hover"})
    assert r.status_code == 200
    assert missions[-1].kind == mission_pb2.MissionCommand.KIND_ABORT_HOVER
    r = client.post("/api/mission/abort", headers=AUTH)
    assert missions[-1].kind == mission_pb2.MissionCommand.KIND_ABORT_LAND
    # the controls name the drone (several drones on one rover, issue 14)
    r = client.post("/api/mission/abort", headers=AUTH, json={"mode": "land", "drone_ids": ["0"]})
    assert r.status_code == 200 and list(missions[-1].drone_ids) == ["0"]
    r = client.post("/api/mission/park", headers=AUTH, json={"drone_id": "0"})
    assert r.status_code == 200, r.text
    assert missions[-1].kind == mission_pb2.MissionCommand.KIND_PARK and list(missions[-1].drone_ids) == ["0"]
    assert r.json()["action"] == "mission.park" and r.json()["target"] == "drone/0"
    assert client.post("/api/mission/park", headers=AUTH, json={"drone_id": "7"}).status_code == 404
    assert client.post("/api/mission/park", headers=AUTH, json={}).status_code == 422


def test_bad_input_gets_404_and_422_naming_the_problem(make_client: MakeClient) -> None:
    client, _ = make_client()
    r = client.post("/api/drones/7/land", headers=AUTH)
    assert r.status_code == 404 and "unknown drone '7'" in r.json()["detail"]
    assert client.post("/api/rovers/9/drive", headers=AUTH, json={"linear_mps": 0.1}).status_code == 404
    assert client.get("/api/drones/7/video.jpg").status_code == 404

    def loc(r: Any) -> list[str]:
        assert r.status_code == 422, r.text
        return [str(e["loc"][-1]) for e in r.json()["detail"]]

    assert loc(client.post("/api/rovers/0/drive", headers=AUTH, json={"linear_mps": "fast"})) == ["linear_mps"]
    assert loc(client.post("/api/rovers/0/drive", headers=AUTH, json={"angular_radps": 0.1})) == ["linear_mps"]
    assert loc(client.post("/api/rovers/0/drive", headers=AUTH, json={"linear_mps": 0.9})) == ["linear_mps"]
    assert loc(client.post("/api/rovers/0/drive", headers=AUTH, json={"linear_mps": 0.1, "angular_radps": 9})) == [
        "angular_radps"
    ]
    assert loc(client.post("/api/mission/abort", headers=AUTH, json={"mode": "sideways"})) == ["mode"]
    assert loc(client.post("/api/mission/start", headers=AUTH, json={"drone_ids": ["a/b"]})) == ["0"]
    assert (
        loc(
            client.post(
                "/api/rovers/0/drive",
                headers=AUTH,
                content=b"{not json",
            )
        )
        != []
    )
    assert loc(client.post("/api/drones/0/land", headers={**AUTH, "X-Operator": "x" * 100})) == ["x-operator"]


def test_no_service_is_503_and_a_silent_one_504(make_client: MakeClient) -> None:
    client, svc = make_client(command_timeout_s=0.6)
    r = client.post("/api/mission/start", headers=AUTH)
    assert r.status_code == 503
    assert "no service answers on" in r.json()["detail"] and "mission/cmd" in r.json()["detail"]
    seen: list[Any] = []
    _answer(
        svc,
        keys.rover_cmd("0"),
        rover_pb2.RoverCommand,
        lambda c: rover_pb2.RoverCommandAck(accepted=True),
        seen,
        delay_s=1.5,
    )
    _wait_queryable(svc, client, keys.rover_cmd("0"))
    r = client.post("/api/rovers/0/drive", headers=AUTH, json={"linear_mps": 0.1})
    assert r.status_code == 504 and "within 0.6 s" in r.json()["detail"]

    # A service that answers with an error reply (its handler raised ValueError): 503 with its reason.
    def refuse(req: Any, _key: str) -> Any:
        raise ValueError("mission is not armed")

    svc.queryable(keys.MISSION_CMD, mission_pb2.MissionCommand, refuse)
    _wait_queryable(svc, client, keys.MISSION_CMD)
    r = client.post("/api/mission/start", headers=AUTH)
    assert r.status_code == 503 and "mission is not armed" in r.json()["detail"]


def test_a_vehicle_seen_on_the_bus_becomes_known(make_client: MakeClient) -> None:
    client, pub_node = make_client()
    st = pub_node.publisher(keys.drone_state("7"), drone_pb2.DroneState)
    assert client.post("/api/drones/7/land", headers=AUTH).status_code == 404
    assert wait_until(lambda: (st.put(drone_state("7")), "7" in client.get("/api/vehicles").json()["drones"])[1], 5.0)
    assert client.post("/api/drones/7/land", headers=AUTH).status_code == 503  # known now, nobody answers


def test_websocket_carries_meta_telemetry_and_image_frames(make_client: MakeClient) -> None:
    client, pub_node = make_client()
    pub = pub_node.publisher(keys.rover_preview("0"), rover_pb2.RgbdFrame)
    stop = threading.Event()

    def publish() -> None:
        i = 0
        while not stop.is_set():
            i += 1
            pub.put(rgbd_frame(i))
            time.sleep(0.05)

    t = threading.Thread(target=publish, daemon=True)
    t.start()
    try:
        with client.websocket_connect("/ws") as ws:
            first = json.loads(ws.receive_text())
            assert first["topic"] == "meta" and first["data"]["rovers"] == ["0"]
            assert first["data"]["panels"]["rover/0/color"].endswith("resight/rover/0/preview")
            seqs: dict[str, set[int]] = {}
            deadline = time.monotonic() + 10
            while (
                time.monotonic() < deadline
                and min(len(seqs.get("rover/0/color", ())), len(seqs.get("rover/0/depth", ()))) < 2
            ):
                m = ws.receive()
                if m.get("bytes"):
                    head, payload = parse_frame(m["bytes"])
                    assert head["type"] == "image" and payload[:2] == b"\xff\xd8"
                    seqs.setdefault(head["stream"], set()).add(head["seq"])
            assert len(seqs["rover/0/color"]) >= 2 and len(seqs["rover/0/depth"]) >= 2
            stats = client.get("/api/clients").json()
            assert len(stats) == 1 and stats[0]["sent"] >= 4
    finally:
        stop.set()
        t.join()


def test_refuses_to_start_outside_dev_without_a_token(monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(UnsafeSettings, match="RESIGHT_DASHBOARD_TOKEN"):
        create_app(DashboardSettings(), env=EnvSettings(env="prod"))
    from resight_dashboard.__main__ import main

    monkeypatch.setenv("RESIGHT_ENV", "prod")
    monkeypatch.delenv("RESIGHT_DASHBOARD_TOKEN", raising=False)
    assert main() == 2
    # With a token it builds; in dev without one a token is generated, never left open.
    assert (
        create_app(DashboardSettings(token="long-enough-1"), env=EnvSettings(env="prod")).state.dash.token
        == "long-enough-1"
    )
    assert len(create_app(DashboardSettings(), env=EnvSettings(env="dev")).state.dash.token) >= 16
