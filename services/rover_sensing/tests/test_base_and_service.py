"""The pyserial UGV driver against the simulator's serial line (a pty, a TCP port by URL); the service
end to end with a TUM folder."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from resight.bus import keys
from resight.bus.node import Node
from resight.v1 import rover_pb2
from resight_map_store.service import MapStoreService
from resight_map_store.settings import MapStoreSettings
from resight_rover_sensing.base import UgvSerialBase, parse_feedback
from resight_rover_sensing.odometry import WheelOdometer, twist_to_wheels
from resight_rover_sensing.service import RoverSensingService
from resight_rover_sensing.settings import RoverSensingSettings
from resight_rover_sensing.tum import TumFolder
from resight_sim.lockstep import SimConfig, Simulation
from resight_sim.realtime import RealtimeRunner
from resight_sim.ugv import TcpLink, UgvBase

ICL = Path("/work/shared/data/icl_livingroom5")


def test_feedback_parsing_converts_units() -> None:
    fb = parse_feedback(b'{"T":1001,"L":0.1,"R":0.2,"odl":1.5,"odr":1.25,"r":1.0,"p":-2.0,"y":90,"v":12.1}', 7)
    assert fb is not None and fb.stamp_ns == 7 and fb.left_distance_m == 1.5
    assert fb.yaw_rad == pytest.approx(math.pi / 2) and fb.pitch_rad == pytest.approx(math.radians(-2.0))
    assert parse_feedback(b'{"T":1,"L":0,"R":0}', 0) is None
    with pytest.raises(ValueError, match="'odr'"):
        parse_feedback(b'{"T":1001,"L":0,"R":0,"odl":1,"r":0,"p":0,"y":0,"v":12}', 0)
    with pytest.raises(ValueError, match="not JSON"):
        parse_feedback(b"{T:1001", 0)


def _simulated_base(runner: RealtimeRunner, line: str, tmp_path: Path) -> tuple[UgvBase, str]:
    """The simulator's base on a pty (its link's path) or on a TCP port of 127.0.0.1 (its URL)."""
    if line == "pty":
        return UgvBase(runner, tmp_path / "rover.tty"), str(tmp_path / "rover.tty")
    tcp = TcpLink("127.0.0.1", 0)
    return UgvBase(runner, serial=tcp), f"socket://127.0.0.1:{tcp.port}"


@pytest.mark.parametrize("line", ["pty", "tcp"])
def test_driver_drives_the_simulated_base(line: str, tmp_path: Path) -> None:
    sim = Simulation(SimConfig(seed=0, drones=0))
    runner = RealtimeRunner(sim, time_scale=1.0)
    ugv, port = _simulated_base(runner, line, tmp_path)
    runner.start()
    ugv.start()
    driver = UgvSerialBase(port)
    try:
        odo = WheelOdometer(0.26)
        first = driver.wait_feedback(0, 3.0)
        assert first is not None
        odo.update(first.left_distance_m, first.right_distance_m)
        left, right = twist_to_wheels(0.3, 0.0, 0.26)
        t_end = time.monotonic() + 1.5
        last = first.stamp_ns
        sent0, got = ugv.feedback_sent, 0
        while time.monotonic() < t_end:
            driver.set_wheel_speeds(left, right)  # renewed: the base stops after 1 s without one
            fb = driver.wait_feedback(last, 1.0)
            assert fb is not None
            last, got = fb.stamp_ns, got + 1
            odo.update(fb.left_distance_m, fb.right_distance_m)
        sent = ugv.feedback_sent - sent0
        # every line the base sent reached the odometry (one may be on the wire at either end);
        # a read that waited out its timeout used to hand over two lines, and only the newer counted
        assert sent >= 20 and abs(got - sent) <= 2, (got, sent)
        driver.stop()
        with runner.lock:
            truth_x = sim.rover.T_world_base[0, 3]
        assert truth_x > 0.2  # it moved forward
        assert odo.T_world_base[0, 3] == pytest.approx(truth_x, abs=0.03)  # odometry tracks it (2 % drift)
        assert abs(odo.T_world_base[1, 3]) < 0.02
        assert driver.bad_lines == 0
    finally:
        driver.close()
        ugv.close()
        runner.close()


def test_driver_reopens_a_tcp_line_after_the_base_restarts() -> None:
    """The simulator restarts (its TCP line closes, a new base listens on the same port): the driver
    opens the line again and the odometers of the new base reach it."""
    sim = Simulation(SimConfig(seed=0, drones=0))
    runner = RealtimeRunner(sim, time_scale=1.0)
    first = UgvBase(runner, serial=TcpLink("127.0.0.1", 0))
    assert isinstance(first.serial, TcpLink)
    port = first.serial.port
    runner.start()
    first.start()
    driver = UgvSerialBase(f"socket://127.0.0.1:{port}")
    second: UgvBase | None = None
    try:
        fb = driver.wait_feedback(0, 3.0)
        assert fb is not None
        for _ in range(20):  # drive 1 s at 0.4 m/s so the odometers count
            driver.set_wheel_speeds(0.4, 0.4)
            time.sleep(0.05)
        before = driver.wait_feedback(driver.latest().stamp_ns, 1.0)  # type: ignore[union-attr]
        assert before is not None and before.left_distance_m > 0.02
        first.close()
        runner.swap(Simulation(SimConfig(seed=1, drones=0)))  # a new world: odometers from 0 again
        second = UgvBase(runner, serial=TcpLink("127.0.0.1", port))
        second.start()
        deadline = time.monotonic() + 5.0
        after = before
        while time.monotonic() < deadline and (after.left_distance_m > 0.01 or driver.reopened == 0):
            got = driver.wait_feedback(after.stamp_ns, 0.5)
            after = got if got is not None else after
        assert driver.reopened == 1
        assert after.left_distance_m < 0.01  # the new base's feedback, not the old one's
        assert isinstance(second.serial, TcpLink) and second.serial.connections == 1
        assert driver.bad_lines == 0
    finally:
        driver.close()
        first.close()
        if second is not None:
            second.close()
        runner.close()


@pytest.mark.skipif(not ICL.is_dir(), reason="shared ICL frames not present")
def test_service_publishes_frames_and_stores_keyframes(make_node: Callable[..., Node], tmp_path: Path) -> None:
    store = MapStoreService(make_node(), MapStoreSettings(db=tmp_path / "m.sqlite", voxel_m=0.02))
    store.start()
    settings = RoverSensingSettings(
        source="tum", tum_dir=ICL, base="none", tum_rate_hz=50.0, keyframe_distance_m=0.04, voxel_m=0.02
    )
    svc = RoverSensingService(make_node(), settings, source=TumFolder(ICL))
    client = make_node()
    frames: list[rover_pb2.RgbdFrame] = []
    five = threading.Event()

    def on_frame(m: rover_pb2.RgbdFrame, _k: str) -> None:
        frames.append(m)
        if len(frames) >= 5:
            five.set()

    client.subscribe(keys.rover_rgbd("0"), rover_pb2.RgbdFrame, on_frame)
    # the folder holds five frames, played once: the subscription must have reached the service's
    # session before the first goes out (a 0.3 s sleep lost frame 0 on a loaded machine: 4 of 5); a
    # probe publisher of the service's own session says when it has
    probe = svc.node.publisher(keys.rover_rgbd("0"), rover_pb2.RgbdFrame)
    deadline = time.monotonic() + 30.0
    while not probe.matched() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert probe.matched(), "the client's subscription never reached rover_sensing's session"
    probe.undeclare()
    svc.start()
    try:
        assert svc.wait_keyframes_stored(3, 30.0), svc.keyframes_sent
        assert five.wait(30.0), len(frames)
        assert [f.seq for f in frames] == sorted(f.seq for f in frames)
        assert frames[0].is_keyframe and frames[0].HasField("odom_T_world_camera")
        assert frames[0].depth.encoding == "16UC1" and frames[0].depth_scale == 5000.0
        assert frames[0].odom_T_world_camera.position_m.x == pytest.approx(2.0, abs=0.01)  # from groundtruth
        # commands are validated and refused without a base
        ack = client.request(
            keys.rover_cmd("0"), rover_pb2.RoverCommand(request_id="a", linear_mps=5.0), rover_pb2.RoverCommandAck
        )
        assert not ack.accepted and "exceeds" in ack.error and ack.request_id == "a"
        ack = client.request(
            keys.rover_cmd("0"), rover_pb2.RoverCommand(request_id="b", linear_mps=0.2), rover_pb2.RoverCommandAck
        )
        assert not ack.accepted and "no base" in ack.error
        assert svc.map is not None and len(svc.map) > 1000
    finally:
        # the store commits before it answers and the service counts a keyframe once the answer is back:
        # compared while keyframes still flow, one may be stored and not yet counted. Closed (its keyframe
        # thread has seen every answer), the two agree
        svc.close()
        stored = store.db.count()
        store.close()
    assert svc.keyframes_sent == stored >= 3
