"""A viewer costs only what it shows: the camera streams reach the dashboard only while someone watches.

Real router, real sessions. "Reach" is checked on both sides: the publisher's matching status (does the
router route its samples anywhere?) and the bridge's own counts of the frames it received.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from resight.bus import keys
from resight.bus.node import Node, Publisher
from resight.testing.bus import wait_until
from resight.v1 import drone_pb2, rover_pb2
from resight_dashboard.app import create_app
from resight_dashboard.bridge import Bridge, RateGate, parse_frame
from resight_dashboard.settings import DashboardSettings
from resight_dashboard.testing import TOKEN, rgbd_frame, video_frame

CAMERA_STREAMS = ("rover/0/preview", "drone/0/video")


class Publishing:
    """Rover RGB-D and drone video at 30 Hz from a second session, until closed."""

    def __init__(self, node: Node) -> None:
        self.rgbd: Publisher[rover_pb2.RgbdFrame] = node.publisher(keys.rover_preview("0"), rover_pb2.RgbdFrame)
        self.video: Publisher[drone_pb2.DroneVideoFrame] = node.publisher(
            keys.drone_video("0"), drone_pb2.DroneVideoFrame
        )
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(1 / 30):
            self.sent += 1
            self.rgbd.put(rgbd_frame(self.sent))
            self.video.put(video_frame(self.sent))

    def routed(self) -> bool:
        """Whether the router has a subscriber for either stream (it sends the samples only then)."""
        return any(p._pub.matching_status.matching for p in (self.rgbd, self.video))  # type: ignore[attr-defined]

    def close(self) -> None:
        self._stop.set()
        self._thread.join()


@pytest.fixture
def setup(
    make_node: Callable[..., Node], tmp_path: Path
) -> Iterator[Callable[..., tuple[TestClient, Bridge, Publishing]]]:
    made: list[tuple[TestClient, Publishing]] = []

    def make(**overrides: Any) -> tuple[TestClient, Bridge, Publishing]:
        settings = DashboardSettings(token=TOKEN, recorder=False, **overrides)
        client = TestClient(create_app(settings, make_node(), recordings_dir=tmp_path / "recordings"))
        client.__enter__()
        pubs = Publishing(make_node())
        made.append((client, pubs))
        bridge = client.app.state.dash.bridge  # type: ignore[attr-defined]
        assert isinstance(bridge, Bridge)
        return client, bridge, pubs

    yield make
    for client, pubs in reversed(made):
        pubs.close()
        client.__exit__(None, None, None)


def _counts(bridge: Bridge) -> dict[str, int]:
    return {s["panel"]: s["count"] for s in bridge.streams() if s["panel"] in CAMERA_STREAMS}


def _frames_until(ws: Any, streams: set[str], after: int = -1, timeout_s: float = 10.0) -> dict[str, list[int]]:
    """Read the socket until each of ``streams`` brought an image of a seq above ``after``; their seqs."""
    seqs: dict[str, list[int]] = {}
    deadline = time.monotonic() + timeout_s
    while not streams <= seqs.keys() and time.monotonic() < deadline:
        m = ws.receive()
        if m.get("bytes"):
            head, payload = parse_frame(m["bytes"])
            assert payload[:2] == b"\xff\xd8"
            if head["seq"] > after:
                seqs.setdefault(head["stream"], []).append(head["seq"])
    assert streams <= seqs.keys(), f"only {sorted(seqs)} within {timeout_s} s"
    return seqs


def test_cameras_reach_the_dashboard_only_while_a_browser_is_connected(setup: Callable[..., Any]) -> None:
    client, bridge, pubs = setup()
    # Nobody watches: the router routes the camera samples nowhere, the bridge counts none.
    assert wait_until(lambda: pubs.sent >= 30, 5.0)
    assert not bridge.cameras_subscribed()
    assert not pubs.routed()
    assert _counts(bridge) == {}
    with client.websocket_connect("/ws") as ws:
        first = _frames_until(ws, {"rover/0/color", "rover/0/depth", "drone/0/video"})
        assert bridge.cameras_subscribed() and pubs.routed()
        assert set(_counts(bridge)) == set(CAMERA_STREAMS)
        watched_seq = max(first["rover/0/color"])
    # The last one left: undeclared, the router stops sending, the counts stop.
    assert wait_until(lambda: not bridge.cameras_subscribed() and not pubs.routed(), 5.0)
    time.sleep(0.3)  # frames in flight when it undeclared
    frozen, sent = _counts(bridge), pubs.sent
    assert wait_until(lambda: pubs.sent >= sent + 20, 5.0)
    assert _counts(bridge) == frozen
    # A new browser gets the newest stored frame at once, then the next frames again.
    with client.websocket_connect("/ws") as ws:
        _frames_until(ws, {"rover/0/color", "drone/0/video"}, after=watched_seq)
        assert _counts(bridge)["rover/0/preview"] > frozen["rover/0/preview"]


def test_two_browsers_keep_the_cameras_until_the_last_one_leaves(setup: Callable[..., Any]) -> None:
    client, bridge, pubs = setup()
    with client.websocket_connect("/ws") as a:
        with client.websocket_connect("/ws") as b:
            _frames_until(b, {"rover/0/color"})
        _frames_until(a, {"rover/0/color"})
        time.sleep(0.3)
        assert bridge.cameras_subscribed() and pubs.routed()
        seen = _counts(bridge)["rover/0/preview"]
        assert wait_until(lambda: _counts(bridge)["rover/0/preview"] > seen, 5.0)
    assert wait_until(lambda: not bridge.cameras_subscribed() and not pubs.routed(), 5.0)


def test_an_http_image_request_subscribes_for_the_lease_and_gets_the_next_frame(setup: Callable[..., Any]) -> None:
    client, bridge, pubs = setup(image_lease_s=1.0)
    assert wait_until(lambda: pubs.sent >= 10, 5.0)
    assert not bridge.cameras_subscribed()
    before = pubs.sent
    r = client.get("/api/rovers/0/color.jpg")  # unwatched: subscribes and waits for the next frame
    assert r.status_code == 200 and r.content[:2] == b"\xff\xd8"
    assert int(r.headers["x-seq"]) > before
    assert bridge.cameras_subscribed()
    assert client.get("/api/drones/0/video.jpg").status_code == 200
    # The lease ends a second after the last request.
    assert wait_until(lambda: not bridge.cameras_subscribed() and not pubs.routed(), 5.0)


def test_the_services_table_does_not_need_the_cameras(
    setup: Callable[..., Any], make_node: Callable[..., Node]
) -> None:
    """Its rates come from each service's health heartbeat, which arrives unwatched too."""
    from resight.runtime import Heartbeat

    client, bridge, pubs = setup()
    other = make_node()
    other.publisher(keys.rover_preview("9"), rover_pb2.RgbdFrame).put(rgbd_frame(1, rover_id="9"))
    hb = Heartbeat(other, "sim", "7", period_s=0.2)
    hb.start()
    try:

        def row() -> dict[str, Any] | None:
            rows = [s for s in client.get("/api/services").json() if s["service"] == "sim" and s["instance"] == "7"]
            return rows[0] if rows and rows[0].get("rates") else None

        assert wait_until(lambda: row() is not None, 10.0)
        got = row()
        assert got is not None
        out = [r for r in got["rates"] if r["outgoing"] and r["key"].endswith("resight/rover/9/preview")]
        assert out and out[0]["count"] == 1
        assert not bridge.cameras_subscribed()
    finally:
        hb.close()


def test_rate_gate_passes_at_most_hz_and_keeps_the_rate_of_a_jittery_stream() -> None:
    gate = RateGate(10.0)
    rng = np.random.default_rng(3)
    # 30 Hz for 3 s with ±3 ms jitter: 10 Hz through, not 7.5 (a strict gate drops the frame that
    # arrives a hair before its period).
    times = np.arange(90) / 30.0 + rng.uniform(-0.003, 0.003, 90)
    passed = [float(t) for t in times if gate.ready("k", float(t))]
    assert passed[0] == times[0]  # the first passes at once
    assert 29 <= len(passed) <= 31
    assert min(np.diff(passed)) > 0.06  # never two frames of the 30 Hz stream in a row
    # Another name has its own grid; after a gap the grid restarts (no burst of owed passes).
    assert gate.ready("other", float(times[-1]))
    late = float(times[-1]) + 10.0
    assert gate.ready("k", late)
    assert not gate.ready("k", late + 1 / 30) and not gate.ready("k", late + 2 / 30)
    assert gate.ready("k", late + 3 / 30)


def test_telemetry_that_arrived_unwatched_is_in_the_state_and_reaches_the_next_browser(
    setup: Callable[..., Any], make_node: Callable[..., Node]
) -> None:
    from resight_dashboard.testing import drone_state

    client, bridge, _ = setup()
    st = make_node().publisher(keys.drone_state("0"), drone_pb2.DroneState)
    assert wait_until(
        lambda: (
            st.put(drone_state(battery=41.0)),
            client.get("/api/state").json()["telemetry"].get("drone/0/state", {}).get("battery_pct") == 41.0,
        )[1],
        10.0,
    )
    st.put(drone_state(battery=40.0))
    assert wait_until(lambda: bridge.telemetry()["drone/0/state"]["battery_pct"] == 40.0, 5.0)
    with client.websocket_connect("/ws") as ws:
        deadline = time.monotonic() + 10
        seen: list[float] = []
        while 40.0 not in seen and time.monotonic() < deadline:
            m = ws.receive()
            if m.get("text"):
                msg = json.loads(m["text"])
                if msg["topic"] == "drone/0/state":
                    seen.append(msg["data"]["battery_pct"])
        assert seen and seen[-1] == 40.0, seen


def _h264_units(n: int, w: int = 480, h: int = 360) -> list[tuple[bytes, bool, int]]:
    """(unit, key frame, green level) of n frames of ``video_frame``'s picture, as a Tello sends them:
    libx264, a key frame every 10."""
    from resight import geometry, video
    from resight.testing.h264 import H264Stream

    enc = H264Stream(w, h, gop=10)
    out = []
    for seq in range(1, n + 1):
        unit = enc.encode(np.asarray(geometry.image_array(video_frame(seq, w=w, h=h).image), np.uint8))
        out.append((unit, video.is_keyframe(unit), 100 + (seq * 37) % 120))
    return out


def test_h264_drone_video_is_decoded_unit_by_unit_and_shown_at_the_image_rate(
    make_node: Callable[..., Node], tmp_path: Path
) -> None:
    import cv2
    from resight.v1 import common_pb2

    settings = DashboardSettings(token=TOKEN, recorder=False, image_max_hz=10.0)
    units = _h264_units(120)
    with TestClient(create_app(settings, make_node(), recordings_dir=tmp_path / "r")) as client:
        pub = make_node().publisher(keys.drone_video("0"), drone_pb2.DroneVideoFrame)
        bridge = client.app.state.dash.bridge  # type: ignore[attr-defined]
        with client.websocket_connect("/ws") as ws:
            assert wait_until(lambda: pub._pub.matching_status.matching, 5.0)  # type: ignore[attr-defined]
            t0 = time.monotonic()
            for seq, (unit, key, _g) in enumerate(units, start=1):
                pub.put(
                    drone_pb2.DroneVideoFrame(
                        header=common_pb2.Header(stamp_ns=time.time_ns(), frame_id="drone/0/camera"),
                        drone_id="0",
                        seq=seq,
                        keyframe=key,
                        image=common_pb2.Image(width=480, height=360, encoding="h264", data=unit),
                        intrinsics=video_frame(seq).intrinsics,
                    )
                )
                time.sleep(max(0.0, t0 + seq / 30 - time.monotonic()))
            shown: list[tuple[int, float]] = []
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline and (not shown or shown[-1][0] < 115):
                m = ws.receive()
                if not m.get("bytes"):
                    continue
                head, payload = parse_frame(m["bytes"])
                if head["stream"] != "drone/0/video":
                    continue
                img = cv2.imdecode(np.frombuffer(payload, np.uint8), cv2.IMREAD_COLOR)
                assert img is not None and img.shape == (360, 480, 3)  # within image_max_side_px: not scaled
                # the picture of the unit it says (BGR: green is channel 1), decoded in order
                shown.append((int(head["seq"]), float(np.median(img[:40, :40, 1]))))
        dec = bridge._h264["0"]
        assert (dec.decoded, dec.gaps, dec.errors) == (120, 0, 0)  # every unit decoded, shown or not
    seqs = [s for s, _g in shown]
    assert seqs == sorted(seqs) and len(seqs) >= 25
    # 120 units at 30 fps = 4 s through a 10 Hz gate: ~40 pictures, never 120
    assert len(seqs) <= 50, seqs
    for seq, green in shown:
        assert abs(green - units[seq - 1][2]) < 6.0, (seq, green, units[seq - 1][2])
