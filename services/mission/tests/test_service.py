"""The mission service on a real Zenoh router, with drone_link and the map store stood in for by
queryables in the test: the drone's frame is asked for (``drone/{id}/video/latest``) when a start, the
pre-flight or the capture needs one, and a failed ask is refused or fails with its reason."""

from __future__ import annotations

import threading
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import pytest
from resight import geometry
from resight.bus import keys
from resight.bus.node import Node
from resight.testing.bus import wait_until
from resight.v1 import common_pb2, drone_pb2, map_pb2, mission_pb2, tracker_pb2
from resight_mission.pipeline import PreflightInputs
from resight_mission.service import MissionService
from resight_mission.settings import MissionSettings

MC = mission_pb2.MissionCommand
INTR = geometry.intrinsics(96, 72, 80.0, 80.0, 47.5, 35.5)


def pixels(seq: int) -> npt.NDArray[np.uint8]:
    return np.random.default_rng(seq).integers(0, 255, (72, 96, 3), dtype=np.uint8)


@dataclass
class FakeDroneLink:
    """drone_link's ``video/latest``: the n-th ask is answered with frame seq n (its pixels seeded by
    n), or refused from ask ``fail_from`` on; and a landed drone's fresh state on the deck."""

    node: Node
    fail_from: int | None = None
    asks: list[int] = field(default_factory=list)

    def start(self) -> None:
        self.node.queryable(keys.drone_video_latest("0"), common_pb2.Header, self._latest)

    def _latest(self, ask: common_pb2.Header, _key: str) -> drone_pb2.DroneVideoFrame:
        n = len(self.asks) + 1
        self.asks.append(ask.stamp_ns)
        if self.fail_from is not None and n >= self.fail_from:
            raise ValueError("no video frame yet from drone 0: the stream has not decoded one")
        frame = drone_pb2.DroneVideoFrame(
            drone_id="0", seq=n, intrinsics=INTR, image=geometry.image_msg(pixels(n), "rgb8")
        )
        frame.header.stamp_ns = 1_000_000 + n
        return frame


@pytest.fixture
def telemetry(make_node: Callable[..., Node]) -> Iterator[None]:
    """A landed drone on the deck (fresh state, ToF 5 cm, 90 %) and a map of 1000 points, at 20 Hz;
    the map store answers the pre-flight's map query with an empty map."""
    node = make_node()
    state = node.publisher(keys.drone_state("0"), drone_pb2.DroneState)
    stats = node.publisher(keys.MAP_STATS, map_pb2.MapStats)
    node.queryable(keys.MAP_QUERY, map_pb2.MapQuery, lambda _q, _k: map_pb2.MapAnswer(count=0))
    stop = threading.Event()

    def loop() -> None:
        while not stop.wait(0.05):
            state.put(drone_pb2.DroneState(drone_id="0", tof_m=0.05, battery_pct=90.0, flying=False, stale=False))
            stats.put(map_pb2.MapStats(points=1000, keyframes=3))

    t = threading.Thread(target=loop, daemon=True)
    t.start()
    yield
    stop.set()
    t.join(timeout=2.0)


@pytest.fixture
def mission(make_node: Callable[..., Node]) -> Iterator[MissionService]:
    svc = MissionService(make_node(), MissionSettings(video_timeout_s=1.0, rate_hz=20.0))
    svc.start()
    yield svc
    svc.close()


def start(client: Node) -> mission_pb2.MissionCommandAck:
    cmd = MC(request_id=uuid.uuid4().hex, kind=MC.KIND_START, drone_ids=["0"], operator="test")
    return client.request(keys.MISSION_CMD, cmd, mission_pb2.MissionCommandAck, timeout_s=5.0)


def start_when_ready(client: Node) -> mission_pb2.MissionCommandAck:
    """START until the service has the telemetry a start needs (the first asks may find none yet)."""
    acks: list[mission_pb2.MissionCommandAck] = []

    def accepted() -> bool:
        acks.append(start(client))
        return acks[-1].accepted

    assert wait_until(accepted, 30.0), acks[-1].error
    return acks[-1]


def final_status(svc: MissionService) -> mission_pb2.MissionStatus:
    # the pre-flight searches ten seats over the deck: seconds on a quiet machine, more on a loaded one
    assert wait_until(lambda: svc.status().state in ("FAILED", "LANDED"), 60.0), svc.status()
    return svc.status()


def test_start_is_refused_with_the_reason_when_drone_link_does_not_answer(
    mission: MissionService, make_node: Callable[..., Node]
) -> None:
    client = make_node()
    ack = start(client)
    key = client.key(keys.drone_video_latest("0"))
    assert not ack.accepted
    assert ack.error == (
        f"no drone video frame: drone_link: nobody answers on {key}: the pre-flight needs the drone's camera"
    )
    assert mission.status().state == "IDLE"


def test_preflight_runs_on_the_frame_asked_for_at_preflight_time(
    mission: MissionService, telemetry: None, make_node: Callable[..., Node], monkeypatch: pytest.MonkeyPatch
) -> None:
    link = FakeDroneLink(make_node())
    link.start()
    taken: list[PreflightInputs | None] = []
    inputs_of = mission.pipeline.preflight_inputs

    def spy() -> PreflightInputs | None:
        taken.append(inputs_of())
        return taken[-1]

    monkeypatch.setattr(mission.pipeline, "preflight_inputs", spy)
    ack = start_when_ready(make_node())
    at_start = len(link.asks)  # the frame the accepted start was checked with
    status = final_status(mission)
    # one more ask, by the pre-flight; the search ran on that frame, not on the start's
    assert len(link.asks) == at_start + 1
    assert len(taken) == 1 and taken[0] is not None
    np.testing.assert_array_equal(taken[0].image, pixels(at_start + 1))
    assert taken[0].intrinsics.fx == pytest.approx(80.0)
    assert mission.pipeline.latest.video is not None and mission.pipeline.latest.video.seq == at_start + 1
    # an empty map: the real search finds nothing to match from the nominal seat or any fallback, and says so
    assert status.mission_id == ack.mission_id
    assert status.reason == (
        "pre-flight failed: only 0 matched 3-D points (need 30) (best of 10 seats over the deck); nominal: the seat"
    )


def test_preflight_fails_with_the_reason_when_the_ask_for_a_frame_fails(
    mission: MissionService, telemetry: None, make_node: Callable[..., Node]
) -> None:
    link = FakeDroneLink(make_node())
    link.start()
    client = make_node()
    start_when_ready(client)
    link.fail_from = len(link.asks) + 1  # the pre-flight's ask is refused
    status = final_status(mission)
    key = client.key(keys.drone_video_latest("0"))
    assert status.reason == (
        f"pre-flight failed: no drone video frame: drone_link: {key}: "
        "no video frame yet from drone 0: the stream has not decoded one"
    )
    assert mission.pipeline.latest.video is None  # the start's frame does not stand in for it


def test_capture_stores_the_frame_asked_for_at_the_fused_pose(
    mission: MissionService, make_node: Callable[..., Node]
) -> None:
    node = make_node()
    link = FakeDroneLink(node)
    link.start()
    stored: list[map_pb2.MapKeyframe] = []

    def keyframe(kf: map_pb2.MapKeyframe, _k: str) -> map_pb2.KeyframeAck:
        stored.append(kf)
        return map_pb2.KeyframeAck(keyframe_id=kf.keyframe_id, stored=True)

    node.queryable(keys.MAP_KEYFRAME, map_pb2.MapKeyframe, keyframe)
    T = geometry.make_T(np.eye(3), (1.0, 2.0, 1.5))
    pose = node.publisher(keys.drone_pose("0"), tracker_pb2.TrackedPose, sensor=False)

    def tracked() -> bool:
        pose.put(tracker_pb2.TrackedPose(drone_id="0", T_world_body=geometry.T_to_pose(T)))
        return mission.pipeline.latest.pose is not None

    assert wait_until(tracked, 5.0)
    mission._capture()  # what the machine's capture action runs
    assert len(stored) == 1 and link.asks and mission.pipeline.observe(0.0, consume=False).scene_sent is True
    kf, n = stored[0], len(link.asks)
    np.testing.assert_array_equal(geometry.image_array(kf.color), pixels(n))
    assert kf.keyframe_id.endswith(f"-{1_000_000 + n}")  # named by the asked frame's stamp
    T_wc = T @ mission.pipeline.setup.T_body_camera
    np.testing.assert_allclose(geometry.pose_to_T(kf.T_world_camera), T_wc, atol=1e-9)
