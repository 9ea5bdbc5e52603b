"""The sim service on a real Zenoh router: raw rover camera frames and truth poses."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from resight.bus import keys
from resight.bus.channels import RingChannel
from resight.bus.node import Node
from resight.geometry import image_array, pose_to_T
from resight.v1 import rover_pb2, sim_pb2
from resight_sim.service import SimService, drone_host
from resight_sim.settings import SimSettings


def test_drone_hosts() -> None:
    assert [drone_host("127.0.0.1", i) for i in range(3)] == ["127.0.0.1", "127.0.0.2", "127.0.0.3"]


@pytest.mark.slow
def test_service_publishes_camera_and_truth(
    make_node: Callable[..., Node], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("RESIGHT_RUN_DIR", str(tmp_path))
    settings = SimSettings(tello_port=0, drone_render_hz=5.0)
    frames: list[rover_pb2.RgbdFrame] = []
    truths: dict[str, list[sim_pb2.TruthPose]] = {"rover": [], "drone": []}
    got = threading.Event()
    client = make_node()

    def on_frame(msg: rover_pb2.RgbdFrame, _key: str) -> None:
        frames.append(msg)
        got.set()

    def on_truth(msg: sim_pb2.TruthPose, key: str) -> None:
        truths["rover" if "/rover/" in key else "drone"].append(msg)

    client.subscribe(keys.sim_camera("0"), rover_pb2.RgbdFrame, on_frame)
    client.subscribe(keys.SIM_TRUTH_ALL, sim_pb2.TruthPose, on_truth, channel=RingChannel(100_000))
    service = SimService(make_node(), settings)
    service.start()
    try:
        assert (tmp_path / "rover-0.tty").is_symlink()
        assert got.wait(20.0)
        time.sleep(1.0)
    finally:
        service.close()
    f = frames[-1]
    assert f.header.frame_id == "rover/0/camera" and f.depth_scale == 1000.0
    assert f.depth.encoding == "16UC1" and f.color.encoding == "rgb8"
    depth = image_array(f.depth)
    assert depth.shape == (480, 640) and depth.dtype == np.uint16
    valid = depth[depth > 0]
    assert 0.5 < valid.size / depth.size < 0.99 and 200 <= valid.min() and valid.max() <= 6000
    # truth every 1/30 s of simulated time (wall-clock rates are the benchmark's business)
    stamps = np.array([m.header.stamp_ns for m in truths["rover"]], np.float64) / 1e9
    gaps = np.diff(stamps)
    assert len(gaps) > 10 and np.median(gaps) == pytest.approx(1 / 30, abs=1 / 60)
    t = truths["drone"][-1]
    assert t.vehicle_id == "0" and not t.flying and t.header.frame_id == "world"
    T_drone = pose_to_T(t.T_world_body)
    T_rover = pose_to_T(truths["rover"][-1].T_world_body)
    assert np.allclose(T_rover[:3, 3], 0.0, atol=1e-6) and abs(T_drone[2, 3] - 0.2605) < 1e-3
