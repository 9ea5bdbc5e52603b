"""The rover put back at a known pose (RoverReset over the bus): estimate and odometer restart there,
the odometers' jump back to 0 is not motion, the next frame is a keyframe, the local map is emptied."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from resight.bus import keys
from resight.bus.channels import FifoChannel
from resight.bus.node import Node
from resight.geometry import T_to_pose, intrinsics, make_T, pose_to_T, rot_z, yaw_of
from resight.v1 import common_pb2, rover_pb2
from resight_map_store.service import MapStoreService
from resight_map_store.settings import MapStoreSettings
from resight_rover_sensing.base import BaseFeedback
from resight_rover_sensing.service import RoverSensingService
from resight_rover_sensing.settings import RoverSensingSettings
from resight_rover_sensing.tum import RgbdSample

INTR = intrinsics(80, 60, 70.0, 70.0, 39.5, 29.5)


class FakeBase:
    """A base whose odometers the test sets (``RoverBasePort``)."""

    def __init__(self) -> None:
        self._cv = threading.Condition()
        self._fb: BaseFeedback | None = None
        self._n = 0
        self.stops = 0

    def feed(self, left_m: float, right_m: float) -> None:
        with self._cv:
            self._n += 1
            self._fb = BaseFeedback(self._n, 0.0, 0.0, left_m, right_m, 0.0, 0.0, 0.0, 12.0)
            self._cv.notify_all()

    def set_wheel_speeds(self, left_mps: float, right_mps: float) -> None:
        pass

    def stop(self) -> None:
        self.stops += 1

    def latest(self) -> BaseFeedback | None:
        return self._fb

    def wait_feedback(self, after_ns: int, timeout_s: float) -> BaseFeedback | None:
        with self._cv:
            self._cv.wait_for(lambda: self._fb is not None and self._fb.stamp_ns > after_ns, timeout_s)
            fb = self._fb
        return fb if fb is not None and fb.stamp_ns > after_ns else None

    def close(self) -> None:
        pass


class FakeSource:
    """Frames the test pushes: a textured plane 2 m in front of the camera."""

    def __init__(self) -> None:
        self._ch: FifoChannel[RgbdSample] = FifoChannel(16)
        self.exhausted = False
        self._rng = np.random.default_rng(3)

    def push(self) -> None:
        rgb = self._rng.integers(0, 255, (60, 80, 3), dtype=np.uint8)
        raw = np.full((60, 80), 2000, np.uint16)
        assert self._ch.put(RgbdSample(time.time(), rgb, raw.astype(np.float32) / 1000, raw, 1000.0, INTR))

    def read(self, timeout_s: float) -> RgbdSample | None:
        return self._ch.get(timeout_s)

    def close(self) -> None:
        self._ch.close()


def _wait(pred: Callable[[], bool], timeout_s: float = 10.0) -> None:
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError("condition not met in time")
        time.sleep(0.02)


class Latest:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.items: list[object] = []

    def add(self, m: object, _k: str) -> None:
        with self.lock:
            self.items.append(m)

    def last(self) -> object | None:
        with self.lock:
            return self.items[-1] if self.items else None


@pytest.fixture
def rig(make_node: Callable[..., Node], tmp_path: Path) -> Iterator[tuple[RoverSensingService, FakeBase, FakeSource]]:
    store = MapStoreService(make_node(), MapStoreSettings(db=tmp_path / "m.sqlite", voxel_m=0.02))
    store.start()
    base, source = FakeBase(), FakeSource()
    settings = RoverSensingSettings(relocalize=False, voxel_m=0.02)
    svc = RoverSensingService(make_node(), settings, source=source, base=base)
    svc.start()
    yield svc, base, source
    svc.close()
    store.close()


def _xy_yaw(T: np.ndarray) -> tuple[float, float, float]:
    return float(T[0, 3]), float(T[1, 3]), yaw_of(T)


def test_reset_restarts_estimate_odometer_and_keyframes(
    rig: tuple[RoverSensingService, FakeBase, FakeSource], make_node: Callable[..., Node]
) -> None:
    svc, base, source = rig
    client = make_node()
    poses, frames, odom = Latest(), Latest(), Latest()
    client.subscribe(keys.rover_pose("0"), rover_pb2.RoverPose, poses.add, channel=FifoChannel(1000))
    client.subscribe(keys.rover_odom("0"), rover_pb2.WheelOdometry, odom.add, channel=FifoChannel(1000))
    client.subscribe(keys.rover_rgbd("0"), rover_pb2.RgbdFrame, frames.add, channel=FifoChannel(100))
    time.sleep(0.3)

    def pose() -> tuple[float, float, float]:
        m = poses.last()
        assert isinstance(m, rover_pb2.RoverPose)
        return _xy_yaw(pose_to_T(m.T_world_base))

    def wheel_pose() -> tuple[float, float, float]:
        m = odom.last()
        assert isinstance(m, rover_pb2.WheelOdometry)
        return _xy_yaw(pose_to_T(m.T_world_base))

    def last_frame() -> rover_pb2.RgbdFrame:
        m = frames.last()
        assert isinstance(m, rover_pb2.RgbdFrame)
        return m

    # drive 1 m straight ahead, take a keyframe there
    for i in range(11):
        base.feed(0.1 * i, 0.1 * i)
        time.sleep(0.01)
    _wait(lambda: poses.last() is not None and abs(pose()[0] - 1.0) < 1e-9)
    source.push()
    _wait(lambda: svc.keyframes_sent == 1)
    assert last_frame().is_keyframe and svc.map is not None and len(svc.map) > 0
    version = svc.map.version
    assert len(svc.pipeline._since_correction) == 1

    # put it back next to where it was, turned by 5°
    T0 = make_T(rot_z(math.radians(5.0)), (1.05, 0.0, 0.0))
    req = rover_pb2.RoverReset(
        header=common_pb2.Header(stamp_ns=time.time_ns()), request_id="x", rover_id="0", T_world_base=T_to_pose(T0)
    )
    ack = client.request(keys.rover_reset("0"), req, rover_pb2.RoverResetAck)
    assert ack.accepted and not ack.error and ack.request_id == "x"
    _wait(lambda: pose() == pytest.approx((1.05, 0.0, math.radians(5.0)), abs=1e-9))  # published at once
    assert len(svc.map) == 0 and svc.map.version > version  # the local map is emptied
    assert svc.pipeline._since_correction == [] and base.stops >= 1

    # the simulator restarted its odometers: 1 m → 0 is not motion
    base.feed(0.0, 0.0)
    n = len(poses.items)
    _wait(lambda: len(poses.items) > n)
    assert pose() == pytest.approx((1.05, 0.0, math.radians(5.0)), abs=1e-9)
    _wait(lambda: wheel_pose() == pytest.approx((1.05, 0.0, math.radians(5.0)), abs=1e-9))  # the odometer too
    # then 10 cm forward, along the new heading
    base.feed(0.1, 0.1)
    c, s = math.cos(math.radians(5.0)), math.sin(math.radians(5.0))
    _wait(lambda: pose() == pytest.approx((1.05 + 0.1 * c, 0.1 * s, math.radians(5.0)), abs=1e-9))
    assert wheel_pose() == pytest.approx((1.05 + 0.1 * c, 0.1 * s, math.radians(5.0)), abs=1e-9)
    # 15 cm and 5° from the last keyframe would not be due; after a reset the next frame is one
    source.push()
    _wait(lambda: svc.keyframes_sent == 2)
    f = last_frame()
    assert f.is_keyframe
    T_cam = pose_to_T(f.odom_T_world_camera) @ np.linalg.inv(svc.localizer.T_base_camera)
    assert _xy_yaw(T_cam) == pytest.approx((1.05 + 0.1 * c, 0.1 * s, math.radians(5.0)), abs=1e-6)
    assert len(svc.map) > 0
    source.push()  # no motion since: an ordinary frame
    _wait(lambda: len(frames.items) >= 3)
    assert not last_frame().is_keyframe and svc.keyframes_sent == 2


def test_reset_refuses_bad_input(
    rig: tuple[RoverSensingService, FakeBase, FakeSource], make_node: Callable[..., Node]
) -> None:
    svc, _, _ = rig
    client = make_node()
    other = client.request(
        keys.rover_reset("0"), rover_pb2.RoverReset(request_id="a", rover_id="7"), rover_pb2.RoverResetAck
    )
    assert not other.accepted and "'7'" in other.error
    bad = rover_pb2.RoverReset(request_id="b", rover_id="0")
    bad.T_world_base.position_m.x = math.nan
    bad.T_world_base.orientation.w = 1.0
    ack = client.request(keys.rover_reset("0"), bad, rover_pb2.RoverResetAck)
    assert not ack.accepted and "T_world_base" in ack.error
    assert svc.resets == 0
    # an unset pose is the world origin
    ok = client.request(keys.rover_reset("0"), rover_pb2.RoverReset(request_id="c"), rover_pb2.RoverResetAck)
    assert ok.accepted and svc.resets == 1
    assert np.allclose(svc.localizer.T_world_base, np.eye(4))
