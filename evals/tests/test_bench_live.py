"""resight bench live's accounting: rates from the services' heartbeats, CPU from /proc.

The benchmark's end-to-end run is the live stack (slow, load-dependent figures: no pass/fail on them);
what can be wrong in its own code is tested here on heartbeats built by hand and on this process."""

from __future__ import annotations

import os
import time

import pytest
from resight.bus import keys
from resight.v1 import common_pb2, health_pb2
from resight_evals import bench_live as bl

PREFIX = "t1"
VIDEO = keys.drone_video("0")
POSE = keys.drone_pose("0")


def hb(
    service: str,
    t_s: float,
    rates: list[tuple[str, bool, int, int]],
    counters: dict[str, float] | None = None,
) -> health_pb2.ServiceHealth:
    return health_pb2.ServiceHealth(
        header=common_pb2.Header(stamp_ns=int(t_s * 1e9)),
        service=service,
        pid=1,
        rates=[
            health_pb2.TopicRate(key=keys.with_prefix(PREFIX, k), outgoing=o, count=c, dropped=d)
            for k, o, c, d in rates
        ],
        counters=counters or {},
    )


def probe_with_beats() -> bl.Probe:
    """drone_link publishes video at 30 Hz; the tracker receives 27 Hz of it and its ring drops 3 Hz;
    the tracker publishes a pose per frame it took. Heartbeats at 1 Hz from t = 0 to 20 s."""
    p = bl.Probe(PREFIX, "0")
    for t in range(21):
        p.on_health(hb("drone_link", t, [(VIDEO, True, 30 * t, 0)]), "")
        p.on_health(
            hb(
                "tracker",
                t + 0.3,  # its own phase
                [(VIDEO, False, 30 * t, 3 * t), (POSE, True, 27 * t, 0)],
                {
                    "tracker.frames_seen": 27.0 * t,
                    "tracker.frames_tracked": 20.0 * t,
                    "tracker.render_requests": 2.0 * t,
                },
            ),
            "",
        )
    return p


def window(t0_s: float, t1_s: float, cpu: dict[str, float]) -> bl.Window:
    return bl.Window(int(t0_s * 1e9), int(t1_s * 1e9), t1_s - t0_s, cpu, 10.0, 100.0, 0.98 * (t1_s - t0_s))


def test_stream_rates_and_drops_come_from_the_heartbeats_inside_each_window() -> None:
    p = probe_with_beats()
    nominal = {VIDEO: (30.0, "drone_link"), POSE: (30.0, "tracker")}
    # two windows; the heartbeats outside them (t < 2, 8 < t < 12, t > 18) do not count
    ws = [window(2.0, 8.0, {}), window(12.0, 18.0, {})]
    s = bl.stream_figures(p, ws, nominal)
    assert s[VIDEO]["hz"] == pytest.approx(30.0)
    assert s[VIDEO]["consumers"]["tracker"]["hz"] == pytest.approx(30.0)
    # drops: tracker beats at 2.3..7.3 and 12.3..17.3 → 5 s each at 3/s
    assert s[VIDEO]["dropped"] == 30 and s[VIDEO]["consumers"]["tracker"]["dropped"] == 30
    assert s[POSE]["hz"] == pytest.approx(27.0) and s[POSE]["consumers"] == {}
    assert s[VIDEO]["publisher"] == "drone_link" and s[VIDEO]["nominal_hz"] == 30.0


def test_a_window_with_fewer_than_two_heartbeats_counts_nothing() -> None:
    p = probe_with_beats()
    s = bl.stream_figures(p, [window(3.1, 3.9, {})], {VIDEO: (30.0, "drone_link")})
    assert s[VIDEO]["hz"] is None and s[VIDEO]["dropped"] == 0


def test_summary_tracker_cpu_and_idle() -> None:
    p = probe_with_beats()
    p.measuring = True
    for lat in range(1, 101):  # 1..100 ms
        p.pose_latency_ms.append(float(lat))
    ws = [window(2.0, 8.0, {"tracker": 3.0, "sim": 6.0}), window(12.0, 18.0, {"tracker": 1.8, "sim": 6.0})]
    out = bl.summarise(p, ws, bl.nominal_rates("0", "0"), "0", [])
    t = out["tracker"]
    assert out["seconds"] == pytest.approx(12.0)
    assert t["frames_in"] == 300  # 30/s over the tracker's 2 x 5 s between heartbeats
    assert t["frames_processed"] == 270 and t["frames_tracked"] == 200
    assert t["latency_ms"]["p50"] == pytest.approx(50.5) and t["latency_ms"]["p99"] == pytest.approx(99.01)
    assert out["render"]["requests"] == 20
    assert out["cpu_pct"] == {"sim": pytest.approx(100.0), "tracker": pytest.approx(40.0)}
    assert out["rover_profile_cpu_pct"] == pytest.approx(40.0)  # tracker only; sim is not a rover service
    assert out["idle_pct"] == pytest.approx(10.0)
    assert out["sim_realtime_factor"] == pytest.approx(0.98)


def test_proc_cpu_is_this_process_cpu_time() -> None:
    before_proc, before = bl.proc_cpu_s(os.getpid()), time.process_time()
    t_end = time.process_time() + 0.3
    x = 0
    while time.process_time() < t_end:
        x += 1
    after_proc, after = bl.proc_cpu_s(os.getpid()), time.process_time()
    assert before_proc is not None and after_proc is not None
    # /proc counts in clock ticks (10 ms): the two clocks agree to a few ticks
    assert after_proc - before_proc == pytest.approx(after - before, abs=0.05)
    assert bl.proc_cpu_s(2**22 + 12345) is None  # no such process


def test_machine_cpu_counts_forward() -> None:
    idle0, total0 = bl.machine_cpu()
    time.sleep(0.1)
    idle1, total1 = bl.machine_cpu()
    assert 0 <= idle0 <= total0 and total1 > total0 and idle1 >= idle0
