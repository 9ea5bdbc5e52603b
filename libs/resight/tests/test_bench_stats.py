"""The bus benchmark's statistics and payload sizes (the timings themselves live in the JSON only)."""

from __future__ import annotations

import numpy as np
import pytest
from resight.bus import bench


def test_percentiles_match_numpy_on_known_latencies() -> None:
    lat_ns = [int(x * 1e6) for x in range(1, 101)]  # 1..100 ms
    s = bench._stats(lat_ns)
    assert s["p50_ms"] == pytest.approx(50.5)
    assert s["p99_ms"] == pytest.approx(float(np.percentile(np.arange(1, 101), 99)))
    assert s["max_ms"] == 100.0
    assert np.isnan(bench._stats([])["p50_ms"])


def test_library_frame_is_a_640x480x3_rgbd_colour_image() -> None:
    color = bytes(640 * 480 * 3)
    frame = bench._frame(color)
    data = frame.SerializeToString()
    assert frame.color.step == 1920 and frame.color.encoding == "rgb8"
    # the raw path sends exactly as many bytes as the library's serialized frame
    assert 921_600 < len(data) < 921_600 + 128


def test_sink_records_latency_from_the_stamp() -> None:
    import time

    sink = bench.Sink()
    sink.add(time.monotonic_ns() - 5_000_000)
    assert sink.count == 1 and 5_000_000 <= sink.latencies_ns[0] < 1_000_000_000
    sink.reset()
    assert sink.count == 0 and sink.latencies_ns == []
