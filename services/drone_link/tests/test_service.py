"""drone_link's video on a real Zenoh router (the port is a fake ``TelloPort`` handing out H.264 units):
every unit published undecoded and in order, and ``drone/{id}/video/latest`` answering the newest
picture, decoded on request from the units since the last key frame — an error before the first key
frame and after a lost unit, until the next key frame."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import numpy.typing as npt
import pytest
from resight import geometry
from resight.bus import keys
from resight.bus.channels import FifoChannel
from resight.bus.node import Node, RequestError
from resight.testing.bus import wait_until
from resight.testing.h264 import H264Stream
from resight.v1 import common_pb2, drone_pb2
from resight_drone_link.port import LinkStats, Reply
from resight_drone_link.service import DroneLink
from resight_drone_link.settings import DroneLinkSettings, DroneSpec
from resight_drone_link.tello_text import StateSample
from resight_drone_link.video import AccessUnit

W, H, GOP = 96, 72, 5


class FakePort:
    """A connected, landed drone whose video units the test hands out (``TelloPort``)."""

    def __init__(self) -> None:
        self.drone_id = "0"
        self._units: list[AccessUnit] = []
        self._cond = threading.Condition()

    def send(self, unit: AccessUnit) -> None:
        with self._cond:
            self._units.append(unit)
            self._cond.notify()

    def connect(self, state_timeout_s: float = 5.0) -> Reply:
        return Reply("ok", "ok", "command", 0.0)

    def control(self, text: str, timeout_s: float) -> Reply:
        return Reply("ok", "ok", text, 0.0)

    def send_no_reply(self, text: str) -> None:
        pass

    def read(self, text: str, parse: Callable[[str], float], timeout_s: float = 3.0) -> float | None:
        return None

    def latest_state(self) -> tuple[StateSample, float] | None:
        return None

    def next_unit(self, timeout_s: float) -> AccessUnit | None:
        with self._cond:
            if not self._units:
                self._cond.wait(timeout_s)
            return self._units.pop(0) if self._units else None

    def start_video(self) -> None:
        pass

    def stats(self) -> LinkStats:
        return LinkStats()

    def close(self) -> None:
        pass


def _pictures(n: int) -> list[npt.NDArray[np.uint8]]:
    rng = np.random.default_rng(4)
    base = rng.integers(0, 255, (H // 8, (W + 8 * n) // 8, 3), dtype=np.uint8).repeat(8, 0).repeat(8, 1)
    return [np.ascontiguousarray(base[:, 8 * i : 8 * i + W]) for i in range(n)]


def _units(pictures: list[npt.NDArray[np.uint8]]) -> list[AccessUnit]:
    enc = H264Stream(W, H, gop=GOP, crf=12)
    out = []
    for i, rgb in enumerate(pictures):
        data = enc.encode(rgb)
        out.append(AccessUnit(i + 1, data, i % GOP == 0, 1_000_000_000 + i * 33_333_333))
    return out


@pytest.fixture
def link(make_node: Callable[..., Node]) -> Iterator[tuple[DroneLink, FakePort]]:
    port = FakePort()
    # no state ever comes from the fake: keep the guard from calling the drone lost and reconnecting
    settings = DroneLinkSettings(
        mission_watchdog=False, reconnect_after_stale_s=1e9, camera_width_px=W, camera_height_px=H, camera_file="fov"
    )
    dl = DroneLink(make_node(), DroneSpec(), settings, port)
    dl.start()
    yield dl, port
    dl.close()


def _ask(client: Node) -> drone_pb2.DroneVideoFrame:
    ask = common_pb2.Header(stamp_ns=1)
    return client.request(keys.drone_video_latest("0"), ask, drone_pb2.DroneVideoFrame, timeout_s=5.0)


def _refusal(client: Node) -> str:
    try:
        return f"answered seq {_ask(client).seq}"
    except RequestError as exc:
        return str(exc)


def test_units_are_published_as_sent_and_the_latest_picture_decoded_on_request(
    link: tuple[DroneLink, FakePort], make_node: Callable[..., Node]
) -> None:
    dl, port = link
    client = make_node()
    got: list[drone_pb2.DroneVideoFrame] = []
    client.subscribe(
        keys.drone_video("0"), drone_pb2.DroneVideoFrame, lambda m, _k: got.append(m), channel=FifoChannel(64)
    )
    # the first asks may go out before the queryable reaches the router
    assert wait_until(lambda: "no video frame yet" in _refusal(client), 10.0)
    assert _refusal(client).endswith(
        "no video frame yet from drone 0: waiting for a key frame (none yet, or a unit was lost since the last)"
    )

    pictures = _pictures(12)
    units = _units(pictures)
    time.sleep(0.5)  # the subscriber's declaration reaches drone_link's publisher (it drops nothing after)
    for u in units[:8]:  # key frames at seq 1 and 6
        port.send(u)
    assert wait_until(lambda: len(got) == 8, 5.0), len(got)
    assert [m.seq for m in got] == list(range(1, 9))
    assert [m.keyframe for m in got] == [i % GOP == 0 for i in range(8)]
    assert all(m.image.encoding == "h264" and m.image.data == u.data for m, u in zip(got, units, strict=False))
    assert [m.header.stamp_ns for m in got] == [u.stamp_ns for u in units[:8]]
    assert (got[0].image.width, got[0].image.height, got[0].intrinsics.width) == (W, H, W)

    # a consumer joining mid-group gets the units since the key frame, undecoded, in order
    grp = client.request(keys.drone_video_group("0"), common_pb2.Header(), drone_pb2.DroneVideoGroup, timeout_s=5.0)
    assert [f.seq for f in grp.frames] == [6, 7, 8] and grp.frames[0].keyframe
    assert [f.image.data for f in grp.frames] == [u.data for u in units[5:8]]
    ans = _ask(client)  # the newest unit (seq 8) decoded from its group (6, 7, 8), as JPEG
    assert ans.seq == 8 and ans.image.encoding == "jpeg" and ans.header.stamp_ns == units[7].stamp_ns
    rgb = np.asarray(geometry.image_array(ans.image), np.float64)
    assert rgb.shape == (H, W, 3)
    err = [float(np.abs(rgb - p).mean()) for p in pictures[:9]]
    # H.264 4:2:0 of random colour blocks: ~11 grey levels off the picture sent, ~80 off the others
    assert int(np.argmin(err)) == 7 and err[7] < 20.0 and err[7] < 0.3 * min(err[:7]), err
    f = math.hypot(W, H) / 2 / math.tan(math.radians(dl.settings.camera_dfov_deg) / 2)
    assert ans.intrinsics.fx == pytest.approx(f) and ans.intrinsics.cx == pytest.approx((W - 1) / 2)

    port.send(units[9])  # seq 9 lost on the way: nothing decodes until the key frame at seq 11
    assert wait_until(lambda: "waiting for a key frame" in _refusal(client), 5.0), _refusal(client)
    port.send(units[10])
    assert wait_until(lambda: _refusal(client) == "answered seq 11", 5.0), _refusal(client)


class StatePort(FakePort):
    """A drone whose state datagrams the test sets (the motors' run time ``time:`` among them)."""

    def __init__(self) -> None:
        super().__init__()
        self.motor_s = 5
        self.h_cm = 80
        self.sent: list[str] = []

    def latest_state(self) -> tuple[StateSample, float] | None:
        from resight_drone_link.tello_text import parse_state

        text = (
            f"pitch:0;roll:0;yaw:0;vgx:0;vgy:0;vgz:0;templ:60;temph:62;tof:80;h:{self.h_cm};bat:90;baro:1.00;"
            f"time:{self.motor_s};agx:0;agy:0;agz:-1000;\r\n"
        )
        return parse_state(text.encode()), time.monotonic()

    def control(self, text: str, timeout_s: float) -> Reply:
        self.sent.append(text)
        return Reply("ok", "ok", text, 0.0)


def test_a_drone_link_started_while_the_drone_flies_learns_it_from_the_motors_run_time(
    make_node: Callable[..., Node],
) -> None:
    """drone_link (re)started in flight thinks the drone is on the deck until the state's motor time moves:
    then it is flying (its commands are no longer refused "not flying"); a drone that came down by itself
    (motor time still for motor_stop_s, and low) is on the ground again; one whose clock stalls high up is not.
    A time that never moved says nothing."""
    port = StatePort()
    settings = DroneLinkSettings(mission_watchdog=False, camera_file="fov", motor_stop_s=3.0)
    dl = DroneLink(make_node(), DroneSpec(), settings, port)
    dl._follow_motors()
    dl._follow_motors()
    assert not dl.flying  # on the deck: the time stands still, nothing learnt
    port.motor_s = 6
    dl._follow_motors()
    assert not dl.flying  # one second more can be the end of a landing
    port.motor_s = 7
    dl._follow_motors()
    assert dl.flying
    cmd = drone_pb2.DroneCommand(drone_id="0", request_id="r1", kind=drone_pb2.DroneCommand.KIND_ROTATE)
    cmd.angle_rad = math.radians(30.0)
    ack = dl._on_command(cmd, "")
    assert ack.outcome == drone_pb2.DroneCommandAck.OUTCOME_OK, ack.error
    assert port.sent and port.sent[-1] == "ccw 30"
    dl._follow_motors()
    dl._motor_changed_t -= 2.0  # two seconds without a new whole second: still flying
    dl._follow_motors()
    assert dl.flying
    dl._motor_changed_t -= 1.5  # 3.5 s without a new second, but 0.8 m up: a stalled clock, not a landing
    dl._follow_motors()
    assert dl.flying
    port.h_cm = 2  # down on the deck: the motors stopped
    dl._follow_motors()
    assert not dl.flying
