"""bench link's arithmetic on made-up heartbeats and counter readings: bytes per second each way from
the proxy's counters, and which keys crossed (a ring channel's drops counted at the mean size, a key
two subscribers on one host received counted once, a host's own publications left out)."""

from __future__ import annotations

import pytest
from resight.testing.proxy import Counters
from resight.v1 import common_pb2, health_pb2
from resight_evals.bench_link import crossing
from resight_evals.bench_live import Probe
from resight_evals.two_hosts import link_rates

S = 1_000_000_000  # ns


def beat(service: str, t_s: float, rates: list[tuple[str, bool, int, int, int]]) -> health_pb2.ServiceHealth:
    return health_pb2.ServiceHealth(
        header=common_pb2.Header(stamp_ns=int(t_s * S)),
        service=service,
        rates=[health_pb2.TopicRate(key=k, outgoing=o, count=c, bytes=b, dropped=d) for k, o, c, b, d in rates],
    )


def test_link_rates_are_bytes_per_second_each_way() -> None:
    a = Counters(t=10.0, up_bytes=1_000, down_bytes=5_000, connections=1)
    b = Counters(t=14.0, up_bytes=9_000, down_bytes=4_005_000, connections=1)
    r = link_rates(a, b)
    assert r == {"rover_to_ground_Bps": 1_000_000.0, "ground_to_rover_Bps": 2_000.0, "seconds": 4.0}


def test_crossing_names_keys_with_their_drops_once_per_host() -> None:
    probe = Probe(prefix="", drone_id="0")
    rgbd, stats, video = "resight/rover/*/rgbd", "resight/map/stats", "resight/drone/*/video"
    for m in (
        # the dashboard took 20 of 30 RGB-D frames (1.5 MB each) in 2 s, its ring dropped 10
        beat("dashboard", 1.0, [(rgbd, False, 0, 0, 0), (video, False, 0, 0, 0)]),
        beat("dashboard", 3.0, [(rgbd, False, 20, 30_000_000, 10), (video, False, 60, 600_000, 0)]),
        # the renderer received the video too, fewer bytes: the key counts once, the larger
        beat("renderer", 1.0, [(video, False, 0, 0, 0)]),
        beat("renderer", 3.0, [(video, False, 30, 300_000, 0)]),
        beat("map_store", 1.0, [(stats, True, 0, 0, 0)]),
        beat("map_store", 3.0, [(stats, True, 2, 400, 0)]),
        # rover side: the tracker received the ground's map stats and the rover's own video; rover_sensing
        # published 40 RGB-D frames (the dashboard's gate let 30 in), drone_link the video
        beat("tracker", 1.0, [(stats, False, 0, 0, 0), (video, False, 0, 0, 0)]),
        beat("tracker", 3.0, [(stats, False, 2, 400, 0), (video, False, 60, 600_000, 0)]),
        beat("rover_sensing", 1.0, [("resight/rover/0/rgbd", True, 0, 0, 0)]),
        beat("rover_sensing", 3.0, [("resight/rover/0/rgbd", True, 40, 60_000_000, 0)]),
        beat("drone_link", 1.0, [("resight/drone/0/video", True, 0, 0, 0)]),
        beat("drone_link", 3.0, [("resight/drone/0/video", True, 60, 600_000, 0)]),
    ):
        probe.on_health(m, "")
    out = crossing(probe, 0, 4 * S)
    to_ground, to_rover = out["rover_to_ground"], out["ground_to_rover"]
    assert list(to_ground) == [rgbd, video]  # largest first
    r = to_ground[rgbd]
    assert r["published_Bps"] == pytest.approx(30_000_000.0) and r["published_hz"] == pytest.approx(20.0)
    assert r["publishers"] == ["rover_sensing"] and r["subscribers"] == ["dashboard"]
    assert r["received_Bps"] == pytest.approx(45_000_000 / 2.0)  # 30 frames arrived at 1.5 MB
    assert r["received_hz"] == pytest.approx(15.0) and r["received_dropped_hz"] == pytest.approx(5.0)
    v = to_ground[video]
    assert v["published_Bps"] == pytest.approx(300_000.0) and v["received_Bps"] == pytest.approx(300_000.0)
    assert sorted(v["subscribers"]) == ["dashboard", "renderer"]
    # of what the rover's services received only the ground's publications crossed
    assert list(to_rover) == [stats]
    assert to_rover[stats]["published_Bps"] == pytest.approx(200.0)
    assert to_rover[stats]["received_Bps"] == pytest.approx(200.0)
