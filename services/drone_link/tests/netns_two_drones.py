"""Runs INSIDE its own network namespace (see test_netns.py): two emulated Tellos on two loopback
addresses (127.0.0.1 and 127.0.0.2), one drone_link with two real djitellopy clients.

djitellopy binds its command (8889) and state (8890) ports once per process and tells drones apart
by the datagrams' source address; the video goes to a port each drone is told with the SDK's
``port`` command (11111 and 11112 here). The test checks that nothing is crossed: one drone flies
while the other sits, and each drone's state and video say so.
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pytest
from resight.bus import keys
from resight.bus.channels import FifoChannel
from resight.bus.node import Node, RequestError
from resight.testing import bus as tbus
from resight.v1 import common_pb2, drone_pb2, mission_pb2
from resight_drone_link.port import DjiTelloPort
from resight_drone_link.service import DroneLinkService
from resight_drone_link.settings import DroneLinkSettings, DroneSpec

K = drone_pb2.DroneCommand
OUT = drone_pb2.DroneCommandAck
TIME_SCALE = 3.0
HOSTS = {"0": "127.0.0.1", "1": "127.0.0.2"}
VIDEO_PORTS = {"0": 11111, "1": 11112}
READY = re.compile(r"emulated Tello ready on udp (127\.0\.0\.\d+):(\d+)")


@dataclass
class Rec:
    states: list[drone_pb2.DroneState] = field(default_factory=list)
    video: list[drone_pb2.DroneVideoFrame] = field(default_factory=list)


@dataclass
class Two:
    svc: DroneLinkService
    node: Node
    rec: dict[str, Rec]
    procs: list[subprocess.Popen[str]]

    def port(self, did: str) -> DjiTelloPort:
        p = self.svc.links[did].port
        assert isinstance(p, DjiTelloPort)
        return p


def start_emulator(host: str, seed: int) -> tuple[subprocess.Popen[str], int]:
    exe = Path(sys.executable).parent / "resight"
    proc = subprocess.Popen(
        [str(exe), "sim", "tello", "--host", host, "--port", "0", "--seed", str(seed)]
        + ["--time-scale", str(TIME_SCALE), "--video-fps", "15", "--render-hz", "5"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    found: list[int] = []
    ready = threading.Event()

    def pump() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            m = READY.search(line)
            if m and not found:
                assert m.group(1) == host
                found.append(int(m.group(2)))
                ready.set()

    threading.Thread(target=pump, daemon=True).start()
    assert ready.wait(90.0), f"emulator on {host} did not start"
    return proc, found[0]


@pytest.fixture(scope="module")
def two() -> Iterator[Two]:
    assert os.environ.get("RESIGHT_NETNS") == "1", "run through test_netns.py (own network namespace)"
    procs_ports = [start_emulator(HOSTS[d], seed=int(d) + 3) for d in ("0", "1")]
    with tbus.open_router() as router:
        bus = tbus.client_settings(router.endpoint, tbus.unique_prefix("two"))
        settings = DroneLinkSettings(
            drones=[
                DroneSpec(id=d, host=HOSTS[d], port=pp[1], video_port=VIDEO_PORTS[d])
                for d, pp in zip(("0", "1"), procs_ports, strict=True)
            ],
            video=True,
            keepalive_period_s=2.0,
            connect_state_timeout_s=10.0,
            fence_min_m=(-3.0, -3.0, 0.2),
            fence_max_m=(6.0, 3.0, 2.4),
        )
        svc_node, node = Node(bus), Node(bus)
        rec = {d: Rec() for d in HOSTS}
        for d in HOSTS:
            node.subscribe(
                keys.drone_state(d),
                drone_pb2.DroneState,
                lambda m, _k, r=rec[d]: r.states.append(m),
                channel=FifoChannel(256),
            )
            node.subscribe(keys.drone_video(d), drone_pb2.DroneVideoFrame, lambda m, _k, r=rec[d]: r.video.append(m))
        alive = threading.Event()
        alive.set()

        def heartbeat() -> None:  # the mission side: drone_link lands a drone whose mission is silent
            pub = node.publisher(keys.MISSION_STATUS, mission_pb2.MissionStatus, sensor=False)
            while alive.is_set():
                pub.put(mission_pb2.MissionStatus(mission_id="two", state="EXPLORE", active=True, drone_id="1"))
                time.sleep(0.25)

        threading.Thread(target=heartbeat, daemon=True).start()
        svc = DroneLinkService(svc_node, settings)
        svc.start()
        try:
            yield Two(svc, node, rec, [p for p, _ in procs_ports])
        finally:
            alive.clear()
            svc.close()
            node.close()
            svc_node.close()
            for p in (p for p, _ in procs_ports):
                p.terminate()
                p.wait(timeout=10)


def cmd(two: Two, did: str, **kw: object) -> drone_pb2.DroneCommandAck:
    req = K(drone_id=did, request_id=f"r{did}-{time.monotonic_ns()}", **kw)  # type: ignore[arg-type]
    ack = two.node.request(keys.drone_cmd(did), req, OUT, timeout_s=40.0)
    assert ack.request_id == req.request_id
    return ack


def last_state(two: Two, did: str, after_s: float) -> drone_pb2.DroneState:
    r = two.rec[did]
    assert tbus.wait_until(lambda: bool(r.states) and r.states[-1].header.stamp_ns > after_s * 1e9, 3.0)
    return r.states[-1]


def frame(two: Two, did: str, after_s: float) -> np.ndarray:
    """Drone ``did``'s picture of a unit that arrived after ``after_s``: drone_link's own answer to
    "the latest frame" (decoded on request from its units since the last key frame)."""
    r = two.rec[did]
    assert tbus.wait_until(lambda: bool(r.video) and r.video[-1].header.stamp_ns > after_s * 1e9, 20.0), did
    assert all(m.image.encoding == "h264" for m in r.video[-5:])
    latest: list[drone_pb2.DroneVideoFrame] = []

    def fresh() -> bool:
        try:
            m = two.node.request(
                keys.drone_video_latest(did), common_pb2.Header(), drone_pb2.DroneVideoFrame, timeout_s=5.0
            )
        except RequestError:
            return False
        latest.append(m)
        return m.header.stamp_ns > after_s * 1e9

    assert tbus.wait_until(fresh, 20.0), did
    img = cv2.imdecode(np.frombuffer(latest[-1].image.data, np.uint8), cv2.IMREAD_GRAYSCALE)
    assert img is not None and img.shape == (720, 960)
    return img.astype(np.float32)


def test_both_connect_on_their_own_addresses(two: Two) -> None:
    assert tbus.wait_until(lambda: all(two.svc.links[d].connected for d in HOSTS), 60.0)
    for d in HOSTS:
        p = two.port(d)
        assert p.host == HOSTS[d]
        # the second drone was told where to stream; the first keeps djitellopy's default
        assert (f"port 8890 {VIDEO_PORTS[d]}" in p.sent) == (VIDEO_PORTS[d] != 11111)
        s = last_state(two, d, time.time())
        assert not s.flying and s.height_m == pytest.approx(0.0, abs=0.05)
        assert s.header.frame_id == f"drone/{d}/body"


def test_one_flies_while_the_other_sits_nothing_crossed(two: Two) -> None:
    t0 = time.time()
    f0_before, f1_before = frame(two, "0", t0), frame(two, "1", t0)
    # different rooms (seeds): the two video streams are not one stream twice
    assert float(np.mean(np.abs(f0_before - f1_before))) > 10.0
    ack = cmd(two, "1", kind=K.KIND_TAKEOFF)
    assert ack.outcome == OUT.OUTCOME_OK, ack.error
    t1 = time.time()
    s1, s0 = last_state(two, "1", t1), last_state(two, "0", t1)
    assert s1.flying and s1.height_m == pytest.approx(0.8, abs=0.15)
    assert not s0.flying and s0.height_m == pytest.approx(0.0, abs=0.05)
    # drone 1's camera rose 0.8 m: its picture changed; drone 0's did not
    f1_after, f0_after = frame(two, "1", t1 + 0.5), frame(two, "0", t1 + 0.5)
    d1 = float(np.mean(np.abs(f1_after - f1_before)))
    d0 = float(np.mean(np.abs(f0_after - f0_before)))
    assert d1 > 8.0 and d0 < 3.0, (d1, d0)
    ack = cmd(two, "1", kind=K.KIND_LAND)
    assert ack.outcome == OUT.OUTCOME_OK, ack.error
    assert not last_state(two, "1", time.time()).flying


def test_then_the_other_flies(two: Two) -> None:
    ack = cmd(two, "0", kind=K.KIND_TAKEOFF)
    assert ack.outcome == OUT.OUTCOME_OK, ack.error
    t = time.time()
    assert last_state(two, "0", t).flying and not last_state(two, "1", t).flying
    ack = cmd(two, "0", kind=K.KIND_LAND)
    assert ack.outcome == OUT.OUTCOME_OK, ack.error
    t = time.time()
    assert not last_state(two, "0", t).flying
    assert all(not math.isnan(s.height_m) for s in two.rec["0"].states + two.rec["1"].states)
