"""Two drones on one rover (issue 14): the mission service runs a mission per drone with the deck as the
shared resource. On a real Zenoh router, drone_link and the tracker stood in for by the test: each fake
drone answers its commands at once and its "tracked pose" follows them. The deck is taken by drone 0: a
START of drone 1 is refused by name until drone 0 PARKs (take-off, a go to its waiting place, land), then
drone 1's mission starts from the floor (its pre-flight from its waiting place); where each drone rests
survives a restart in its checkpoint."""

from __future__ import annotations

import json
import math
import threading
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np
import pytest
from resight import geometry, vehicles
from resight.bus import keys
from resight.bus.node import Node, RequestError
from resight.testing.bus import wait_until
from resight.v1 import common_pb2, drone_pb2, map_pb2, mission_pb2, tracker_pb2
from resight_mission import park
from resight_mission.service import MissionService
from resight_mission.settings import MissionSettings

MC = mission_pb2.MissionCommand
DK = drone_pb2.DroneCommand
WAIT = {"0": (-0.7, 0.8, 0.0), "1": (0.25, 0.75, math.pi / 2)}
SEAT = (float(vehicles.SEAT_IN_BASE_M[0]), 0.0, float(vehicles.SEAT_IN_BASE_M[2]))


def test_go_target_is_the_world_offset_in_the_body_frame() -> None:
    # facing +y (yaw 90°): a world offset of +1 m in y is straight ahead, -0.2 m in z is down
    t = park.go_target(np.array([0.1, 0.0, 1.0]), math.pi / 2, (0.1, 1.0), 0.8)
    np.testing.assert_allclose(t, [1.0, 0.0, -0.2], atol=1e-12)
    # facing -x (yaw 180°): a world offset of -0.5 m in x is ahead, +0.3 m in y is to the right (-y body)
    t = park.go_target(np.array([0.0, 0.0, 0.8]), math.pi, (-0.5, 0.3), 0.8)
    np.testing.assert_allclose(t, [0.5, -0.3, 0.0], atol=1e-12)
    assert park.can_go(np.array([0.0, -0.2, 0.0])) and not park.can_go(np.array([0.19, -0.19, 0.05]))
    with pytest.raises(ValueError, match="at most 4 m"):
        park.go_target(np.array([0.0, 0.0, 0.8]), 0.0, (5.0, 0.0), 0.8)


@dataclass
class FakeDrone:
    """One drone's drone_link and tracker: commands answered OK (a take-off climbs to 0.8 m, a go moves by
    its body-frame target, a land comes down to the floor, or the deck when over it); its fresh state,
    its newest video frame and its tracked pose at 20 Hz."""

    node: Node
    drone_id: str
    xyz: list[float]
    yaw: float = 0.0
    flying: bool = False
    commands: list[drone_pb2.DroneCommand] = field(default_factory=list)

    def start(self, stop: threading.Event) -> None:
        d = self.drone_id
        self.node.queryable(keys.drone_cmd(d), DK, self._cmd)
        self.node.queryable(keys.drone_video_latest(d), common_pb2.Header, self._video)
        state = self.node.publisher(keys.drone_state(d), drone_pb2.DroneState)
        pose = self.node.publisher(keys.drone_pose(d), tracker_pb2.TrackedPose)

        def loop() -> None:
            while not stop.wait(0.05):
                state.put(drone_pb2.DroneState(drone_id=d, tof_m=0.05, battery_pct=90.0, flying=self.flying))
                T = geometry.body_pose(*self.xyz, self.yaw)
                pose.put(
                    tracker_pb2.TrackedPose(
                        drone_id=d,
                        position_m=geometry.vec3(self.xyz),
                        yaw_rad=self.yaw,
                        T_world_body=geometry.T_to_pose(T),
                        covariance=[1e-4 if i % 4 == 0 else 0.0 for i in range(9)],
                    )
                )

        threading.Thread(target=loop, daemon=True).start()

    def _cmd(self, c: drone_pb2.DroneCommand, _k: str) -> drone_pb2.DroneCommandAck:
        self.commands.append(c)
        if c.kind == DK.KIND_TAKEOFF:
            self.flying, self.xyz[2] = True, self.xyz[2] + vehicles.DRONE_TAKEOFF_HEIGHT_M
        elif c.kind == DK.KIND_GO:
            cy, sy = math.cos(self.yaw), math.sin(self.yaw)
            x, y, z = c.target_m.x, c.target_m.y, c.target_m.z
            self.xyz = [self.xyz[0] + cy * x - sy * y, self.xyz[1] + sy * x + cy * y, self.xyz[2] + z]
        elif c.kind == DK.KIND_LAND:
            on_deck = abs(self.xyz[0] - SEAT[0]) < 0.15 and abs(self.xyz[1]) < 0.15
            self.flying, self.xyz[2] = False, SEAT[2] if on_deck else vehicles.DRONE_HALF_H_M
        return drone_pb2.DroneCommandAck(
            drone_id=self.drone_id, request_id=c.request_id, kind=c.kind, outcome=drone_pb2.DroneCommandAck.OUTCOME_OK
        )

    def _video(self, _ask: common_pb2.Header, _k: str) -> drone_pb2.DroneVideoFrame:
        img = np.zeros((72, 96, 3), np.uint8)
        return drone_pb2.DroneVideoFrame(
            drone_id=self.drone_id,
            seq=1,
            intrinsics=geometry.intrinsics(96, 72, 80.0, 80.0, 47.5, 35.5),
            image=geometry.image_msg(img, "rgb8"),
        )


@pytest.fixture
def drones(make_node: Callable[..., Node]) -> Iterator[dict[str, FakeDrone]]:
    """Drone 0 seated on the deck, drone 1 at its waiting place; a map of 1000 points (an empty map
    answers the pre-flight's query)."""
    node = make_node()
    stop = threading.Event()
    fleet = {
        "0": FakeDrone(node, "0", list(SEAT)),
        "1": FakeDrone(node, "1", [WAIT["1"][0], WAIT["1"][1], vehicles.DRONE_HALF_H_M], WAIT["1"][2]),
    }
    for f in fleet.values():
        f.start(stop)
    stats = node.publisher(keys.MAP_STATS, map_pb2.MapStats)
    node.queryable(keys.MAP_QUERY, map_pb2.MapQuery, lambda _q, _k: map_pb2.MapAnswer(count=0))

    def loop() -> None:
        while not stop.wait(0.1):
            stats.put(map_pb2.MapStats(points=1000, keyframes=3))

    threading.Thread(target=loop, daemon=True).start()
    yield fleet
    stop.set()


def two_drone_settings() -> MissionSettings:
    return MissionSettings(drone_ids=["0", "1"], wait_places=WAIT, rate_hz=20.0, video_timeout_s=1.0)


def ask(client: Node, kind: int, *ids: str) -> mission_pb2.MissionCommandAck:
    cmd = MC(request_id=uuid.uuid4().hex, kind=kind, drone_ids=list(ids), operator="test")  # type: ignore[arg-type]
    return client.request(keys.MISSION_CMD, cmd, mission_pb2.MissionCommandAck, timeout_s=5.0)


def until_accepted(client: Node, kind: int, *ids: str) -> mission_pb2.MissionCommandAck:
    acks: list[mission_pb2.MissionCommandAck] = []

    def ok() -> bool:
        acks.append(ask(client, kind, *ids))
        return acks[-1].accepted

    assert wait_until(ok, 30.0), acks[-1].error
    return acks[-1]


def test_the_deck_is_shared_park_clears_it_and_the_next_drone_starts_from_its_waiting_place(
    make_node: Callable[..., Node], drones: dict[str, FakeDrone]
) -> None:
    svc = MissionService(make_node(), two_drone_settings())
    svc.start()
    client = make_node()
    try:
        assert svc.deck_holder() == "0"
        assert wait_until(lambda: not svc.missions["1"].park_refusal().startswith("drone link"), 30.0)
        assert ask(client, MC.KIND_START, "1").error == "the deck is taken by drone 0: PARK it first"
        assert ask(client, MC.KIND_START).error == "KIND_START names one drone (drone_ids), of ['0', '1']"
        assert ask(client, MC.KIND_PARK, "1").error == "drone 1 is not on the deck"
        with pytest.raises(RequestError, match=r"unknown drone id\(s\) \['7'\]"):
            ask(client, MC.KIND_START, "7")

        seen: list[mission_pb2.MissionStatus] = []
        client.subscribe(keys.MISSION_STATUS, mission_pb2.MissionStatus, lambda m, _k: seen.append(m))
        until_accepted(client, MC.KIND_PARK, "0")
        assert wait_until(lambda: svc.status("0").state == "PARKED", 30.0), svc.status("0")
        # take-off, the go to the waiting place (one correcting go at most), land
        kinds = [c.kind for c in drones["0"].commands]
        assert kinds[0] == DK.KIND_TAKEOFF and kinds[-1] == DK.KIND_LAND and DK.KIND_GO in kinds
        go = next(c for c in drones["0"].commands if c.kind == DK.KIND_GO)
        # from the seat 0.8 m up, facing +x: the waiting place is behind and to the left, same height
        want = park.go_target(np.array([SEAT[0], 0.0, SEAT[2] + 0.8]), 0.0, WAIT["0"][:2], 0.8)
        assert (go.target_m.x, go.target_m.y, go.target_m.z) == pytest.approx(tuple(want))
        assert drones["0"].xyz[:2] == pytest.approx(WAIT["0"][:2])
        assert wait_until(lambda: any(m.drone_id == "0" and m.state == "PARKED" for m in seen), 15.0)
        assert any(m.drone_id == "0" and m.state == "PARKING" and m.active for m in seen)
        assert svc.deck_holder() == ""  # drone 0 rests where it landed, off the deck

        # drone 1's mission now: from the floor, its pre-flight from its waiting place
        ack = until_accepted(client, MC.KIND_START, "1")
        m1 = svc.missions["1"]
        with m1._lock:
            nominal = m1.pipeline.nominal_seat()
            assert not m1.pipeline.machine.config.start_on_deck
        np.testing.assert_allclose(nominal, park.waiting_pose(WAIT["1"]), atol=1e-12)
        # (an empty map: the pre-flight fails, and says it searched from the waiting place)
        assert wait_until(lambda: svc.status("1").state == "FAILED", 60.0), svc.status(
            "1"
        )  # an SIFT pre-flight: slow on a loaded machine
        st = svc.status("1")
        assert st.mission_id == ack.mission_id and st.drone_id == "1"
        assert "nominal: the waiting place" in st.reason
    finally:
        svc.close()
    # where each drone rests is in its checkpoint: a restarted service knows the deck is free
    snap = json.loads(svc.missions["0"].checkpoint_path.read_text())
    assert snap["drone_id"] == "0" and isinstance(snap["rests_at"], list)
    again = MissionService(make_node(), two_drone_settings())
    again.start()
    try:
        assert again.deck_holder() == ""
        T = again.missions["0"].rests_at
        assert T is not None and T[:2, 3] == pytest.approx(WAIT["0"][:2], abs=1e-6)
    finally:
        again.close()


def test_settings_refuse_a_waiting_place_or_deck_drone_the_service_does_not_fly() -> None:
    with pytest.raises(ValueError, match=r"wait_places names drones this service does not fly: \['5'\]"):
        MissionSettings(drone_ids=["0", "1"], wait_places={"5": (0.0, 1.0, 0.0)})
    with pytest.raises(ValueError, match="on_deck '3' is none of the drones"):
        MissionSettings(drone_ids=["0", "1"], on_deck="3")
    with pytest.raises(ValueError, match="distinct"):
        MissionSettings(drone_ids=["0", "0"])
    s = MissionSettings(drone_ids=["0", "1"])
    assert s.wait_place("1") == vehicles.wait_place("1") and s.first_on_deck() == "0"
