"""drone_link's ``drone/{id}/video/latest`` queryable on a real Zenoh router: the newest frame it
published, by seq, and a clear error reply before the first (the port is a fake ``TelloPort``)."""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterator

import numpy as np
import numpy.typing as npt
import pytest
from resight import geometry
from resight.bus import keys
from resight.bus.node import Node, RequestError
from resight.testing.bus import wait_until
from resight.v1 import common_pb2, drone_pb2
from resight_drone_link.port import LinkStats, Reply
from resight_drone_link.service import DroneLink
from resight_drone_link.settings import DroneLinkSettings, DroneSpec
from resight_drone_link.tello_text import StateSample


class FakePort:
    """A connected, landed drone whose decoded frames the test sets (``TelloPort``)."""

    def __init__(self) -> None:
        self.drone_id = "0"
        self._frame: tuple[int, npt.NDArray[np.uint8]] | None = None
        self._lock = threading.Lock()

    def show(self, seq: int, rgb: npt.NDArray[np.uint8]) -> None:
        with self._lock:
            self._frame = (seq, rgb)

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

    def latest_frame(self) -> tuple[int, npt.NDArray[np.uint8]] | None:
        with self._lock:
            return self._frame

    def start_video(self) -> None:
        pass

    def stats(self) -> LinkStats:
        return LinkStats()

    def close(self) -> None:
        pass


@pytest.fixture
def link(make_node: Callable[..., Node]) -> Iterator[tuple[DroneLink, FakePort]]:
    port = FakePort()
    # no state ever comes from the fake: keep the guard from calling the drone lost and reconnecting
    settings = DroneLinkSettings(mission_watchdog=False, reconnect_after_stale_s=1e9, video_encoding="rgb8")
    dl = DroneLink(make_node(), DroneSpec(), settings, port)
    dl.start()
    yield dl, port
    dl.close()


def _ask(client: Node) -> drone_pb2.DroneVideoFrame:
    ask = common_pb2.Header(stamp_ns=1)
    return client.request(keys.drone_video_latest("0"), ask, drone_pb2.DroneVideoFrame, timeout_s=2.0)


def _seq(client: Node) -> int:
    """The answered frame's seq; -1 while drone_link still answers "no frame yet"."""
    try:
        return int(_ask(client).seq)
    except RequestError:
        return -1


def _frame(seed: int) -> npt.NDArray[np.uint8]:
    return np.random.default_rng(seed).integers(0, 255, (72, 96, 3), dtype=np.uint8)


def test_latest_video_answers_the_newest_frame_and_an_error_before_the_first(
    link: tuple[DroneLink, FakePort], make_node: Callable[..., Node]
) -> None:
    dl, port = link
    client = make_node()
    errors: list[str] = []

    def refused() -> bool:  # the first asks may go out before the queryable reaches the router
        try:
            _ask(client)
        except RequestError as exc:
            errors.append(str(exc))
        return bool(errors) and "no video frame yet" in errors[-1]

    assert wait_until(refused, 10.0), errors
    assert errors[-1].endswith("no video frame yet from drone 0: the stream has not decoded one"), errors[-1]

    first, second = _frame(1), _frame(2)
    port.show(7, first)
    assert wait_until(lambda: _seq(client) == 7, 5.0)
    port.show(8, second)
    assert wait_until(lambda: _seq(client) == 8, 5.0)
    got = _ask(client)  # the loop publishes nothing new without a new seq: still frame 8
    assert got.seq == 8 and got.drone_id == "0"
    assert got.header.frame_id == "drone/0/camera" and got.header.stamp_ns > 0
    np.testing.assert_array_equal(geometry.image_array(got.image), second)
    # the intrinsics of this frame's size from the diagonal FOV: f = (diagonal / 2) / tan(dfov / 2)
    assert (got.intrinsics.width, got.intrinsics.height) == (96, 72)
    f = 60.0 / math.tan(math.radians(dl.settings.camera_dfov_deg) / 2)
    assert got.intrinsics.fx == pytest.approx(f) and got.intrinsics.fy == pytest.approx(f)
    assert got.intrinsics.cx == pytest.approx(47.5) and got.intrinsics.cy == pytest.approx(35.5)
