"""Runs INSIDE its own network namespace (see test_netns.py): the real djitellopy client, through
drone_link, against the simulator's Tello emulator on loopback; faults injected with real datagrams.

Not collected on its own (the file name does not start with test_); test_netns.py runs it with
``unshare -rn`` so djitellopy's fixed ports 8889/8890/11111 are this namespace's alone.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from resight.bus import keys
from resight.bus.node import Node
from resight.testing import bus as tbus
from resight.v1 import drone_pb2, tracker_pb2
from resight_drone_link.service import DroneLinkService
from resight_drone_link.settings import DroneLinkSettings, DroneSpec

K = drone_pb2.DroneCommand
OUT = drone_pb2.DroneCommandAck


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def emulator() -> Iterator[subprocess.Popen[bytes]]:
    assert os.environ.get("RESIGHT_NETNS") == "1", "run through test_netns.py (own network namespace)"
    port = free_udp_port()
    exe = Path(sys.executable).parent / "resight"
    proc = subprocess.Popen(
        [str(exe), "sim", "tello", "--host", "127.0.0.1", "--port", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    proc.port = port  # type: ignore[attr-defined]
    time.sleep(1.5)
    assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else "emulator exited"
    yield proc
    proc.send_signal(signal.SIGCONT)
    proc.terminate()
    proc.wait(timeout=10)


@pytest.fixture(scope="module")
def stack(emulator: subprocess.Popen[bytes]) -> Iterator[tuple[DroneLinkService, Node]]:
    with tbus.open_router() as router:
        prefix = tbus.unique_prefix("netns")
        bus = tbus.client_settings(router.endpoint, prefix)
        settings = DroneLinkSettings(
            drones=[DroneSpec(id="0", host="127.0.0.1", port=emulator.port)],  # type: ignore[attr-defined]
            video=False,
            keepalive_period_s=2.0,
            mission_silence_s=60.0,
            fence_min_m=(-1.0, -3.0, 0.2),
            fence_max_m=(6.0, 3.0, 2.4),
        )
        svc_node, node = Node(bus), Node(bus)
        svc = DroneLinkService(svc_node, settings)
        svc.start()
        yield svc, node
        t0 = time.monotonic()
        svc.close()
        assert time.monotonic() - t0 < 20.0  # no 21 s hang in djitellopy's __del__
        node.close()
        svc_node.close()


def cmd(node: Node, timeout_s: float = 30.0, **kw: object) -> drone_pb2.DroneCommandAck:
    return node.request(keys.drone_cmd("0"), K(drone_id="0", **kw), OUT, timeout_s=timeout_s)  # type: ignore[arg-type]


def publish_pose(node: Node, x: float, y: float, z: float, yaw: float) -> None:
    pub = node.publisher(keys.drone_pose("0"), tracker_pb2.TrackedPose)
    msg = tracker_pb2.TrackedPose(drone_id="0", yaw_rad=yaw)
    msg.position_m.x, msg.position_m.y, msg.position_m.z = x, y, z
    for _ in range(5):
        pub.put(msg)
        time.sleep(0.05)


def inject(port: int, data: bytes) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.sendto(data, ("127.0.0.1", port))


def test_state_in_si_at_10_hz(stack: tuple[DroneLinkService, Node]) -> None:
    _svc, node = stack
    got: list[drone_pb2.DroneState] = []
    node.subscribe(keys.drone_state("0"), drone_pb2.DroneState, lambda m, _k: got.append(m))
    time.sleep(1.2)
    assert 8 <= len(got) <= 15
    s = got[-1]
    assert not s.stale and 0 < s.battery_pct <= 100
    assert s.acceleration_mps2.z == pytest.approx(-9.8, abs=0.5)  # at rest: −1 g on z


def test_refusals_send_nothing(stack: tuple[DroneLinkService, Node]) -> None:
    svc, node = stack
    port = svc.links["0"].port
    before = list(port.sent)  # type: ignore[attr-defined]
    assert before, "connect sent 'command'"
    ack = cmd(node, kind=K.KIND_MOVE, direction=K.DIRECTION_FORWARD, distance_m=0.5)
    assert ack.outcome == OUT.OUTCOME_REJECTED and "not flying" in ack.error
    ack = cmd(node, kind=K.KIND_LAND)
    assert ack.outcome == OUT.OUTCOME_REJECTED and "not flying" in ack.error
    assert (
    )  # type: ignore[attr-defined]
    assert list(port.sent) == before  # type: ignore[attr-defined]


def test_fly_move_rotate_land(stack: tuple[DroneLinkService, Node]) -> None:
    svc, node = stack
    port = svc.links["0"].port
    ack = cmd(node, kind=K.KIND_TAKEOFF)
    assert ack.outcome == OUT.OUTCOME_OK, ack.error
    assert ack.sent == "takeoff"
    # out of range: names the limit, nothing sent
    n_sent = len(port.sent)  # type: ignore[attr-defined]
    ack = cmd(node, kind=K.KIND_MOVE, direction=K.DIRECTION_FORWARD, distance_m=5.5)
    assert ack.outcome == OUT.OUTCOME_REJECTED and "SDK range" in ack.error
    ack = cmd(node, kind=K.KIND_TAKEOFF)
    assert ack.outcome == OUT.OUTCOME_REJECTED and "already flying" in ack.error
    # geofence needs the tracker's pose: none yet → refused
    ack = cmd(node, kind=K.KIND_MOVE, direction=K.DIRECTION_FORWARD, distance_m=0.5)
    assert ack.outcome == OUT.OUTCOME_REJECTED and "geofence" in ack.error
    publish_pose(node, 5.5, 0.0, 1.0, 0.0)
    ack = cmd(node, kind=K.KIND_MOVE, direction=K.DIRECTION_FORWARD, distance_m=1.0)
    assert ack.outcome == OUT.OUTCOME_REJECTED and "x_max=6.00" in ack.error
    assert len(port.sent) == n_sent  # type: ignore[attr-defined]
    publish_pose(node, 0.0, 0.0, 1.0, 0.0)
    ack = cmd(node, kind=K.KIND_MOVE, direction=K.DIRECTION_FORWARD, distance_m=0.5)
    assert ack.outcome == OUT.OUTCOME_OK, ack.error
    assert ack.sent == "forward 50"
    assert list(port.sent).count("forward 50") == 1  # flown once, never re-sent
    ack = cmd(node, kind=K.KIND_ROTATE, angle_rad=math.radians(-30))
    assert ack.outcome == OUT.OUTCOME_OK and ack.sent == "cw 30"
    # hover beyond 15 s would auto-land the Tello without the keep-alive
    ack = cmd(node, kind=K.KIND_HOVER, duration_s=3.0)
    assert ack.outcome == OUT.OUTCOME_OK and ack.duration_s == pytest.approx(3.0, abs=0.3)
    assert svc.links["0"].flying
    ack = cmd(node, kind=K.KIND_LAND)
    assert ack.outcome == OUT.OUTCOME_OK, ack.error
    assert not svc.links["0"].flying


def test_garbage_and_extra_replies_are_skipped(stack: tuple[DroneLinkService, Node]) -> None:
    svc, _node = stack
    port = svc.links["0"].port
    from resight_drone_link import tello_text

    bad0 = port.stats().bad_replies
    inject(8889, b"\xff\xfe\x00\x81garbage")
    inject(8889, b"ok")  # a stray ok (e.g. after emergency) must not shift answers
    time.sleep(0.1)
    battery = port.read("battery?", tello_text.parse_battery_pct)
    assert battery is not None and 0 < battery <= 100
    assert port.stats().bad_replies >= bad0 + 2
    assert port.control("command", 3.0).outcome == "ok"


def test_bad_state_datagram_does_not_stop_state(stack: tuple[DroneLinkService, Node]) -> None:
    svc, _node = stack
    port = svc.links["0"].port
    bad0 = port.stats().bad_datagrams
    inject(8890, b"\xff\xfe\xfd non-ascii state")
    time.sleep(0.5)
    inject(8890, b"pitch:1;roll:")  # ASCII but truncated
    time.sleep(0.5)
    st = port.latest_state()
    assert st is not None and time.monotonic() - st[1] < 0.3  # state still arriving
    assert port.stats().bad_datagrams >= bad0 + 2


def test_stale_state_reported_within_half_a_second(
    stack: tuple[DroneLinkService, Node], emulator: subprocess.Popen[bytes]
) -> None:
    _svc, node = stack
    seen: list[tuple[float, bool]] = []
    node.subscribe(
        keys.drone_link("0"),
        drone_pb2.DroneLinkStatus,
        lambda m, _k: seen.append((time.monotonic(), m.state_stale)),
    )
    time.sleep(0.6)
    t_stop = time.monotonic()
    emulator.send_signal(signal.SIGSTOP)
    try:
        assert tbus.wait_until(lambda: any(s and t > t_stop for t, s in seen), 2.0)
    finally:
        emulator.send_signal(signal.SIGCONT)
    t_stale = min(t for t, s in seen if s and t > t_stop)
    assert t_stale - t_stop < 0.5
    assert tbus.wait_until(lambda: seen[-1][1] is False, 3.0)


def test_emergency_always_goes_through(stack: tuple[DroneLinkService, Node]) -> None:
    svc, node = stack
    ack = cmd(node, kind=K.KIND_TAKEOFF)
    assert ack.outcome == OUT.OUTCOME_OK, ack.error
    ack = cmd(node, kind=K.KIND_EMERGENCY, operator="test")
    assert ack.outcome == OUT.OUTCOME_OK and ack.sent == "emergency"
    assert not svc.links["0"].flying
    # the link stays in step after emergency's (possible) extra ok
    assert svc.links["0"].port.control("command", 3.0).outcome == "ok"
