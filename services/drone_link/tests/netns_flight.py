"""Runs INSIDE its own network namespace (see test_netns.py): the real djitellopy client, through
drone_link's service on a real Zenoh bus, against the simulator's Tello emulator on loopback; faults
injected with real datagrams.

Not collected on its own (the file name does not start with test_); test_netns.py runs it with
``unshare -rn`` so djitellopy's fixed ports 8889/8890/11111 are this namespace's alone.

The emulator runs at ``--time-scale 3`` (three simulated seconds per wall second) to keep the test short;
every drone-side duration below is checked in the drone's own clock (the state's flight time).
"""

from __future__ import annotations

import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from resight.bus import keys
from resight.bus.channels import FifoChannel
from resight.bus.node import Node
from resight.testing import bus as tbus
from resight.v1 import drone_pb2, mission_pb2, tracker_pb2
from resight_drone_link.port import DjiTelloPort
from resight_drone_link.service import DroneLinkService
from resight_drone_link.settings import DroneLinkSettings, DroneSpec

K = drone_pb2.DroneCommand
OUT = drone_pb2.DroneCommandAck
TIME_SCALE = 3.0
MISSION_SILENCE_S = 2.0
RECONNECT_AFTER_STALE_S = 1.5
READY = re.compile(r"emulated Tello ready on udp 127\.0\.0\.1:(\d+)")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Emulator:
    proc: subprocess.Popen[str]
    port: int
    log: list[str] = field(default_factory=list)
    ready_at: float = math.nan  # time.monotonic() of its "ready" line


@dataclass
class Recorder:
    states: list[drone_pb2.DroneState] = field(default_factory=list)
    links: list[tuple[float, drone_pb2.DroneLinkStatus]] = field(default_factory=list)
    acks: list[drone_pb2.DroneCommandAck] = field(default_factory=list)
    video: list[drone_pb2.DroneVideoFrame] = field(default_factory=list)
    mission_alive: threading.Event = field(default_factory=threading.Event)

    def last_state(self) -> drone_pb2.DroneState:
        assert self.states, "no DroneState on the bus"
        return self.states[-1]


@dataclass
class Stack:
    svc: DroneLinkService
    node: Node
    rec: Recorder
    emu: Emulator
    started_at: float

    @property
    def port(self) -> DjiTelloPort:
        p = self.svc.links["0"].port
        assert isinstance(p, DjiTelloPort)
        return p


def start_emulator(port: int) -> Emulator:
    exe = Path(sys.executable).parent / "resight"
    proc = subprocess.Popen(
        [str(exe), "sim", "tello", "--host", "127.0.0.1", "--port", str(port)]
        + ["--time-scale", str(TIME_SCALE), "--video-fps", "15", "--render-hz", "5"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    emu = Emulator(proc, port)

    def pump() -> None:  # keep its stderr drained (a full pipe would block it) and spot "ready"
        assert proc.stderr is not None
        for line in proc.stderr:
            emu.log.append(line.rstrip())
            if math.isnan(emu.ready_at) and READY.search(line):
                emu.ready_at = time.monotonic()

    threading.Thread(target=pump, daemon=True).start()
    return emu


@pytest.fixture(scope="module")
def stack() -> Iterator[Stack]:
    assert os.environ.get("RESIGHT_NETNS") == "1", "run through test_netns.py (own network namespace)"
    emu = start_emulator(free_udp_port())
    with tbus.open_router() as router:
        bus = tbus.client_settings(router.endpoint, tbus.unique_prefix("netns"))
        settings = DroneLinkSettings(
            drones=[DroneSpec(id="0", host="127.0.0.1", port=emu.port)],
            video=True,
            keepalive_period_s=2.0,  # wall s = 6 simulated s, well inside the 15 s auto-land
            mission_silence_s=MISSION_SILENCE_S,
            connect_state_timeout_s=10.0,
            reconnect_after_stale_s=RECONNECT_AFTER_STALE_S,
            fence_min_m=(-1.0, -3.0, 0.2),
            fence_max_m=(6.0, 3.0, 2.4),
        )
        svc_node, node = Node(bus), Node(bus)
        rec = Recorder()
        node.subscribe(
            keys.drone_state("0"),
            drone_pb2.DroneState,
            lambda m, _k: rec.states.append(m),
            channel=FifoChannel(64),
        )
        node.subscribe(
            keys.drone_link("0"),
            drone_pb2.DroneLinkStatus,
            lambda m, _k: rec.links.append((time.monotonic(), m)),
            channel=FifoChannel(64),
        )
        node.subscribe(
            keys.drone_ack("0"),
            drone_pb2.DroneCommandAck,
            lambda m, _k: rec.acks.append(m),
            channel=FifoChannel(64),
        )
        node.subscribe(
            keys.drone_video("0"),
            drone_pb2.DroneVideoFrame,
            lambda m, _k: rec.video.append(m),
            channel=FifoChannel(256),  # every H.264 unit: a lost one breaks the units after it
        )
        heartbeat = threading.Thread(target=mission_heartbeat, args=(node, rec), daemon=True)
        rec.mission_alive.set()
        heartbeat.start()
        # drone_link starts while the emulator is still importing: its first `command` is lost and it
        # must connect by itself once the emulator answers (the failure this test used to have).
        t0 = time.monotonic()
        svc = DroneLinkService(svc_node, settings)
        svc.start()
        st = Stack(svc, node, rec, emu, t0)
        try:
            yield st
        finally:
            rec.mission_alive.clear()
            t_close = time.monotonic()
            svc.close()
            assert time.monotonic() - t_close < 20.0  # no 21 s hang in djitellopy's __del__
            node.close()
            svc_node.close()
            st.emu.proc.send_signal(signal.SIGCONT)
            st.emu.proc.terminate()
            st.emu.proc.wait(timeout=10)


def mission_heartbeat(node: Node, rec: Recorder) -> None:
    """The mission side, alive while ``rec.mission_alive`` is set: MissionStatus at 4 Hz."""
    pub = node.publisher(keys.MISSION_STATUS, mission_pb2.MissionStatus, sensor=False)
    while True:
        rec.mission_alive.wait()
        pub.put(mission_pb2.MissionStatus(mission_id="netns", state="EXPLORE", active=True, drone_id="0"))
        time.sleep(0.25)


def cmd(stack: Stack, timeout_s: float = 40.0, **kw: object) -> drone_pb2.DroneCommandAck:
    req = K(drone_id="0", request_id=f"r{time.monotonic_ns()}", **kw)  # type: ignore[arg-type]
    ack = stack.node.request(keys.drone_cmd("0"), req, OUT, timeout_s=timeout_s)
    assert ack.request_id == req.request_id and ack.kind == req.kind
    # the same ack is published on …/ack for whoever did not ask
    assert tbus.wait_until(lambda: any(a.request_id == req.request_id for a in stack.rec.acks), 2.0)
    return ack


def publish_pose(stack: Stack, x: float, y: float, z: float, yaw: float) -> None:
    """What the tracker would publish: the geofence needs a fresh pose."""
    pub = stack.node.publisher(keys.drone_pose("0"), tracker_pb2.TrackedPose)
    msg = tracker_pb2.TrackedPose(drone_id="0", yaw_rad=yaw)
    msg.position_m.x, msg.position_m.y, msg.position_m.z = x, y, z
    for _ in range(4):
        pub.put(msg)
        time.sleep(0.05)


def inject(port: int, data: bytes) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.sendto(data, ("127.0.0.1", port))


def fresh_state(stack: Stack, after: float) -> drone_pb2.DroneState:
    """The first DroneState stamped after ``after`` (time.time())."""
    n = len(stack.rec.states)
    assert tbus.wait_until(
        lambda: any(s.header.stamp_ns > after * 1e9 and not s.stale for s in stack.rec.states[n - 1 :]), 3.0
    )
    return next(s for s in stack.rec.states[n - 1 :] if s.header.stamp_ns > after * 1e9 and not s.stale)


# --- tests, in flight order (module-scoped stack) ----------------------------------------------
def test_connects_to_a_late_emulator_and_publishes_si_state(stack: Stack) -> None:
    assert tbus.wait_until(lambda: stack.svc.links["0"].connected, 40.0), stack.emu.log[-5:]
    assert not math.isnan(stack.emu.ready_at)
    # the emulator came up after drone_link's first `command`, so it took a retry to connect
    assert stack.emu.ready_at > stack.started_at
    assert list(stack.port.sent).count("command") >= 2
    assert tbus.wait_until(lambda: any(l.connected for _t, l in stack.rec.links), 3.0)
    n0, t0 = len(stack.rec.states), time.monotonic()
    time.sleep(1.0)
    rate = (len(stack.rec.states) - n0) / (time.monotonic() - t0)
    assert 5.0 <= rate <= 15.0  # the drone's 10 Hz (loosely: 2 busy cores)
    s = stack.rec.last_state()
    assert not s.stale and not s.flying and 20.0 < s.battery_pct <= 100.0
    # SI: agz −1000 mg at rest → −9.8 m/s²; on the floor h = 0 m, ToF a few cm (not cm numbers)
    assert s.acceleration_mps2.z == pytest.approx(-9.81, abs=0.3)
    assert abs(s.acceleration_mps2.x) < 0.3 and abs(s.acceleration_mps2.y) < 0.3
    assert s.height_m == pytest.approx(0.0, abs=0.05)
    assert 0.0 <= s.tof_m < 0.3
    assert abs(s.pitch_rad) < 0.1 and abs(s.roll_rad) < 0.1
    assert s.header.frame_id == "drone/0/body"
    assert abs(s.header.stamp_ns / 1e9 - time.time()) < 1.0


def test_refusals_while_landed_send_nothing(stack: Stack) -> None:
    before = list(stack.port.sent)
    ack = cmd(stack, kind=K.KIND_MOVE, direction=K.DIRECTION_FORWARD, distance_m=0.5)
    assert ack.outcome == OUT.OUTCOME_REJECTED and "not flying" in ack.error and ack.sent == ""
    ack = cmd(stack, kind=K.KIND_LAND)
    assert ack.outcome == OUT.OUTCOME_REJECTED and "not flying" in ack.error
    ack = cmd(stack, kind=K.KIND_UNSPECIFIED)
    assert ack.outcome == OUT.OUTCOME_REJECTED and "unknown command kind" in ack.error
    req = K(drone_id="7", request_id="wrong-drone", kind=K.KIND_TAKEOFF)
    ack = stack.node.request(keys.drone_cmd("0"), req, OUT, timeout_s=5.0)
    assert ack.outcome == OUT.OUTCOME_REJECTED and "'7'" in ack.error
    assert list(stack.port.sent) == before


def test_takes_off_and_flies_a_square(stack: Stack) -> None:
    port, rec = stack.port, stack.rec
    ack = cmd(stack, kind=K.KIND_TAKEOFF)
    assert ack.outcome == OUT.OUTCOME_OK, ack.error
    assert ack.sent == "takeoff" and ack.duration_s > 0.5
    s = fresh_state(stack, time.time())
    assert s.flying and s.height_m == pytest.approx(0.8, abs=0.15)  # take-off height in metres
    assert s.tof_m == pytest.approx(s.height_m, abs=0.25)

    # refused while flying: each names its limit, nothing goes to the drone
    n_sent = len(port.sent)
    ack = cmd(stack, kind=K.KIND_MOVE, direction=K.DIRECTION_FORWARD, distance_m=5.5)
    assert ack.outcome == OUT.OUTCOME_REJECTED and "SDK range 0.20..5.00 m" in ack.error
    ack = cmd(stack, kind=K.KIND_ROTATE, angle_rad=math.radians(400))
    assert ack.outcome == OUT.OUTCOME_REJECTED and "1..360°" in ack.error
    ack = cmd(stack, kind=K.KIND_HOVER, duration_s=500.0)
    assert ack.outcome == OUT.OUTCOME_REJECTED and "max_hover_s=60" in ack.error
    ack = cmd(stack, kind=K.KIND_TAKEOFF)
    assert ack.outcome == OUT.OUTCOME_REJECTED and "already flying" in ack.error
    ack = cmd(stack, kind=K.KIND_MOVE, direction=K.DIRECTION_FORWARD, distance_m=0.5)
    assert ack.outcome == OUT.OUTCOME_REJECTED and "no pose estimate" in ack.error  # no tracker yet
    publish_pose(stack, 5.8, 0.0, 1.0, 0.0)
    ack = cmd(stack, kind=K.KIND_MOVE, direction=K.DIRECTION_FORWARD, distance_m=0.5)
    assert ack.outcome == OUT.OUTCOME_REJECTED and "x_max=6.00 m" in ack.error
    assert len(port.sent) == n_sent

    # the square: 4 × (forward 0.5 m, ccw 90°), the geofence checked against the tracker's pose
    x, y, yaw = 0.0, 0.0, 0.0
    speeds: list[float] = []
    yaws: list[float] = []
    for leg in range(4):
        publish_pose(stack, x, y, 1.0, yaw)
        n = len(rec.states)
        ack = cmd(stack, kind=K.KIND_MOVE, direction=K.DIRECTION_FORWARD, distance_m=0.5)
        assert ack.outcome == OUT.OUTCOME_OK, (leg, ack.error)
        assert ack.sent == "forward 50"
        speeds.append(max(math.hypot(m.velocity_mps.x, m.velocity_mps.y) for m in rec.states[n:]))
        x, y = x + 0.5 * math.cos(yaw), y + 0.5 * math.sin(yaw)
        yaw_before = fresh_state(stack, time.time()).yaw_rad
        ack = cmd(stack, kind=K.KIND_ROTATE, angle_rad=math.pi / 2)
        assert ack.outcome == OUT.OUTCOME_OK and ack.sent == "ccw 90", ack.error
        yaw += math.pi / 2
        yaws.append(math.remainder(fresh_state(stack, time.time()).yaw_rad - yaw_before, 2 * math.pi))
    assert list(port.sent).count("forward 50") == 4  # each leg flown once, never re-sent
    # velocities in m/s (the wire has dm/s): a 0.5 m leg at up to 1 m/s
    assert all(0.2 < v < 1.5 for v in speeds), speeds
    # yaw counter-clockwise positive: each ccw 90 turns the reported yaw by about +90° (the simulated
    # drone, like the real one, over/under-rotates by several degrees; integer degrees on the wire)
    assert all(abs(d - math.pi / 2) < math.radians(20) for d in yaws), [math.degrees(d) for d in yaws]
    assert fresh_state(stack, time.time()).height_m == pytest.approx(0.8, abs=0.2)


def test_keepalive_keeps_a_hovering_drone_up_past_the_auto_land(stack: Stack) -> None:
    """The Tello (and the emulator) lands after 15 s without a command; drone_link's keep-alive must
    keep a drone hovering on purpose in the air."""
    port = stack.port
    assert stack.svc.links["0"].flying
    s0 = fresh_state(stack, time.time())
    n_sent = len(port.sent)
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:  # hover until the drone's own clock says > 16 s passed
        ack = cmd(stack, kind=K.KIND_HOVER, duration_s=3.0)
        assert ack.outcome == OUT.OUTCOME_OK and ack.sent == "", ack.error
        assert ack.duration_s == pytest.approx(3.0, abs=0.3)
        if fresh_state(stack, time.time()).flight_time_s - s0.flight_time_s >= 17:
            break
    s1 = fresh_state(stack, time.time())
    assert s1.flight_time_s - s0.flight_time_s >= 17, "the simulation fell behind"
    during = list(port.sent)[n_sent:]
    assert during and set(during) == {"command"}, during  # only keep-alives went out
    assert s1.flying and s1.height_m == pytest.approx(0.8, abs=0.2), s1.height_m  # still up


def test_mission_silence_lands_the_drone(stack: Stack) -> None:
    link = stack.svc.links["0"]
    assert link.flying
    stack.rec.mission_alive.clear()
    t0 = time.monotonic()
    assert tbus.wait_until(lambda: not link.flying, MISSION_SILENCE_S + 15.0)
    assert time.monotonic() - t0 > MISSION_SILENCE_S - 0.5  # not before the silence timeout
    assert list(stack.port.sent)[-1] == "land"
    s = fresh_state(stack, time.time())
    assert not s.flying and s.height_m == pytest.approx(0.0, abs=0.1)
    stack.rec.mission_alive.set()


def test_video_frames_with_the_camera_files_intrinsics(stack: Stack) -> None:
    from resight import video

    # the emulator's key frame every 30 units at 15 fps: two groups within ~5 s
    assert tbus.wait_until(lambda: sum(m.keyframe for m in stack.rec.video) >= 2, 20.0), "no key frames"
    units = list(stack.rec.video)
    fr = units[-1]
    assert fr.header.frame_id == "drone/0/camera" and fr.image.encoding == "h264"
    assert all(b.seq == a.seq + 1 for a, b in zip(units, units[1:], strict=False))  # every unit, in order
    first_key = next(i for i, m in enumerate(units) if m.keyframe)
    dec = video.H264Decoder()
    pics = [dec.decode(m.image.data, int(m.seq), m.keyframe) for m in units[first_key:]]
    assert all(p is not None for p in pics) and dec.errors == 0
    last = pics[-1]
    assert last is not None
    img = last.rgb()
    assert img.shape == (720, 960, 3)
    assert float(img.std()) > 10.0  # a rendered room
    assert (fr.image.width, fr.image.height) == (960, 720)
    # RESIGHT_DRONE_LINK_CAMERA_FILE=tello (default): the published Tello calibration and its lens distortion
    assert (fr.intrinsics.fx, fr.intrinsics.fy, fr.intrinsics.cx) == (921.170702, 919.018377, 459.904354)
    assert fr.intrinsics.distortion_model == "plumb_bob" and len(fr.intrinsics.distortion) == 5
    assert stack.rec.video[-1].seq > stack.rec.video[0].seq


def test_garbage_and_extra_replies_are_skipped(stack: Stack) -> None:
    from resight_drone_link import tello_text

    port = stack.port
    bad0 = port.stats().bad_replies
    inject(8889, b"\xff\xfe\x00\x81garbage")
    inject(8889, b"ok")  # a stray ok (e.g. after emergency) must not shift answers
    time.sleep(0.1)
    battery = port.read("battery?", tello_text.parse_battery_pct)
    assert battery is not None and battery == pytest.approx(stack.rec.last_state().battery_pct, abs=1.0)
    assert port.stats().bad_replies >= bad0 + 2
    assert port.control("command", 3.0).outcome == "ok"
    assert tbus.wait_until(lambda: stack.rec.links[-1][1].bad_replies >= bad0 + 2, 2.0)  # on the bus


def test_bad_state_datagrams_do_not_stop_state(stack: Stack) -> None:
    port = stack.port
    bad0 = port.stats().bad_datagrams
    restarts0 = port.stats().state_restarts
    inject(8890, b"\xff\xfe\xfd non-ascii state")  # kills djitellopy's state thread
    assert tbus.wait_until(lambda: port.stats().state_restarts > restarts0, 2.0)
    t = time.monotonic()
    assert tbus.wait_until(lambda: (st := port.latest_state()) is not None and st[1] > t, 2.0)  # back
    inject(8890, b"pitch:1;roll:")  # ASCII but truncated
    inject(8890, b"ok")  # djitellopy turns this into an empty dict
    time.sleep(0.3)
    st = port.latest_state()
    assert st is not None and time.monotonic() - st[1] < 0.3  # state still arriving
    assert port.stats().bad_datagrams >= bad0 + 3
    s = fresh_state(stack, time.time())
    assert s.bad_datagrams >= bad0 + 3 and not s.stale


def test_stale_state_reported_within_half_a_second(stack: Stack) -> None:
    rec = stack.rec
    time.sleep(0.3)
    t_stop = time.monotonic()
    stack.emu.proc.send_signal(signal.SIGSTOP)  # the drone falls silent
    try:
        assert tbus.wait_until(lambda: any(l.state_stale and t > t_stop for t, l in rec.links), 2.0)
        assert tbus.wait_until(lambda: rec.last_state().stale, 1.0)
    finally:
        stack.emu.proc.send_signal(signal.SIGCONT)
    t_stale = min(t for t, l in rec.links if l.state_stale and t > t_stop)
    assert t_stale - t_stop < 0.5
    assert tbus.wait_until(lambda: not rec.links[-1][1].state_stale and not rec.last_state().stale, 3.0)


def test_reconnects_after_the_drone_restarts(stack: Stack) -> None:
    """A power-cycled Tello forgets SDK mode and sends nothing until it gets ``command`` again."""
    link, rec = stack.svc.links["0"], stack.rec
    stack.emu.proc.kill()
    stack.emu.proc.wait(timeout=5)
    t_kill = time.monotonic()
    n_cmd = list(stack.port.sent).count("command")
    n_streamon = list(stack.port.sent).count("streamon")
    # the same drone back on the same address; it needs seconds to come up, and stays silent until
    # it gets `command`
    stack.emu = start_emulator(stack.emu.port)
    assert tbus.wait_until(lambda: not rec.links[-1][1].connected, 8.0)  # reported on the bus
    assert time.monotonic() - t_kill > RECONNECT_AFTER_STALE_S - 0.2  # not at the first gap
    assert rec.last_state().stale
    assert tbus.wait_until(lambda: link.connected and rec.links[-1][1].connected, 40.0), stack.emu.log[-5:]
    assert list(stack.port.sent).count("command") > n_cmd
    s = fresh_state(stack, time.time())
    assert not s.flying and s.height_m == pytest.approx(0.0, abs=0.05)
    assert tbus.wait_until(lambda: list(stack.port.sent).count("streamon") > n_streamon, 6.0)  # video again
    seq = rec.video[-1].seq
    assert tbus.wait_until(lambda: rec.video[-1].seq > seq + 2, 20.0), "video did not resume"


def test_emergency_always_goes_through(stack: Stack) -> None:
    link, port = stack.svc.links["0"], stack.port
    ack = cmd(stack, kind=K.KIND_TAKEOFF)
    assert ack.outcome == OUT.OUTCOME_OK, ack.error
    # emergency while a long move is flying (its exchange waits for the drone's ok): sent at once,
    # and the move's wait ends; without that the move would end with ok and emergency come after
    publish_pose(stack, 0.0, 0.0, 1.0, 0.0)
    acks: list[drone_pb2.DroneCommandAck] = []
    move = threading.Thread(
        target=lambda: acks.append(cmd(stack, kind=K.KIND_MOVE, direction=K.DIRECTION_FORWARD, distance_m=3.0))
    )
    move.start()
    assert tbus.wait_until(lambda: "forward 300" in port.sent, 3.0)
    time.sleep(0.2)  # under way (a 3 m leg takes seconds)
    ack = cmd(stack, kind=K.KIND_EMERGENCY, operator="test")
    assert ack.outcome == OUT.OUTCOME_OK and ack.sent == "emergency"
    move.join(timeout=5.0)
    assert acks and acks[0].outcome == OUT.OUTCOME_FAILED, acks
    assert "interrupted by emergency" in acks[0].error
    assert not link.flying and list(port.sent)[-2:] == ["forward 300", "emergency"]
    # the motors stopped: the drone falls to the floor, short of the 3 m
    assert tbus.wait_until(lambda: stack.rec.last_state().height_m < 0.1, 5.0)
    # the link stays in step after emergency's (possible) extra ok
    assert port.control("command", 3.0).outcome == "ok"


def test_without_keepalive_the_drone_lands_by_itself_and_moves_fail(stack: Stack) -> None:
    """The negative control of the keep-alive test: the emulator does land a drone left without a
    command for 15 s, and the drone's refusal comes back in the ack as OUTCOME_FAILED."""
    link, rec = stack.svc.links["0"], stack.rec
    s0 = fresh_state(stack, time.time())  # flight time before the take-off (its last command)
    link.settings.keepalive_period_s = 1e9  # keep-alive off for this drone
    # and drone_link not told by the motors' stopped run time that it landed (it would refuse the move
    # "not flying" before sending it: the drone's own refusal is what this test is about)
    link.settings.motor_stop_s = 1e9
    ack = cmd(stack, kind=K.KIND_TAKEOFF)
    assert ack.outcome == OUT.OUTCOME_OK, ack.error
    n_sent = len(stack.port.sent)
    assert tbus.wait_until(lambda: rec.last_state().height_m < 0.05, 20.0), rec.last_state().height_m
    landed = rec.last_state()
    assert len(stack.port.sent) == n_sent  # nothing was sent: the drone landed by itself
    assert 15 <= landed.flight_time_s - s0.flight_time_s <= 20  # 15 s after take-off, plus the descent
    publish_pose(stack, 0.0, 0.0, 1.0, 0.0)
    ack = cmd(stack, kind=K.KIND_MOVE, direction=K.DIRECTION_UP, distance_m=0.3)
    assert ack.outcome == OUT.OUTCOME_FAILED and ack.sent == "up 30"
    assert "drone answered 'error Motor stop'" in ack.error
