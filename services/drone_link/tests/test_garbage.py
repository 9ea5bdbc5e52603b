"""Garbage into drone_link (issue 16, item 6): commands and poses of the right type with arbitrary
content (hypothesis), state datagrams that are not a Tello's, and video datagrams that are not H.264.
Only ``ValueError`` naming the problem may come out of the pure parts, the service answers every command
with an acknowledgement, garbage datagrams are counted and warned once, and a valid command, pose, state
or unit after the garbage is still handled as it should be."""

from __future__ import annotations

import importlib.util
import logging
import math
import os
import shutil
import socket
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from google.protobuf.message import DecodeError
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from resight.bus.node import Node
from resight.testing.h264 import H264Stream
from resight.v1 import common_pb2, drone_pb2, tracker_pb2
from resight_drone_link import safety, tello_text
from resight_drone_link.port import LinkStats, Reply
from resight_drone_link.service import DroneLink, DroneLinkService
from resight_drone_link.settings import DroneLinkSettings, DroneSpec
from resight_drone_link.tello_text import StateSample
from resight_drone_link.video import DATAGRAM_BYTES, AccessUnit, H264Receiver

HERE = Path(__file__).parent
Kind = drone_pb2.DroneCommand.Kind
Direction = drone_pb2.DroneCommand.Direction
Outcome = drone_pb2.DroneCommandAck.Outcome

FUZZ = settings(max_examples=200, deadline=None, database=None, derandomize=True)
LIVE = settings(
    max_examples=30, deadline=None, database=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)

weird = st.one_of(
    st.floats(),
    st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0, 1e308, -1e308, 5e-324, 2.0**63, 1e15]),
)


def parsed(msg_type: type[drone_pb2.DroneCommand]) -> st.SearchStrategy[drone_pb2.DroneCommand]:
    """Right-type messages of arbitrary content: random bytes that parse as one."""

    def parse(b: bytes) -> drone_pb2.DroneCommand | None:
        try:
            return msg_type.FromString(b)
        except DecodeError:
            return None

    return st.binary(max_size=120).map(parse).filter(lambda m: m is not None)  # type: ignore[return-value]


commands = st.one_of(
    parsed(drone_pb2.DroneCommand),
    st.builds(
        lambda kind, direction, d, a, s, dur, x, y, z, did: drone_pb2.DroneCommand(
            kind=kind,
            direction=direction,
            distance_m=d,
            angle_rad=a,
            speed_mps=s,
            duration_s=dur,
            target_m=common_pb2.Vec3(x=x, y=y, z=z),
            drone_id=did,
            request_id="r",
        ),
        st.integers(-(2**31), 2**31 - 1) | st.sampled_from(list(Kind.values())),  # unknown kinds too
        st.integers(-(2**31), 2**31 - 1) | st.sampled_from(list(Direction.values())),
        weird,
        weird,
        weird,
        weird,
        weird,
        weird,
        weird,
        st.sampled_from(["", "0", "1", "x"]),
    ),
)
contexts = st.builds(
    safety.Context,
    flying=st.booleans(),
    battery_pct=st.none() | st.floats(0, 100),  # what the state parser lets through
    state_stale=st.booleans(),
    position_m=st.none() | st.tuples(*[st.floats(-10, 10)] * 3),  # _on_pose keeps only finite poses
    yaw_rad=st.none() | st.floats(-10, 10),
    pose_age_s=st.floats(0, 1e9) | st.just(math.inf),
)

SDK_TEXT = {"emergency", "streamon", "streamoff", "takeoff", "land"}


@FUZZ
@given(commands, contexts)
def test_any_command_is_planned_or_refused_by_name(cmd: drone_pb2.DroneCommand, ctx: safety.Context) -> None:
    limits = safety.Limits()
    try:
        plan = safety.plan(cmd, ctx, limits)
    except safety.Rejected as exc:
        assert str(exc)
    else:
        assert math.isfinite(plan.timeout_s) and plan.timeout_s >= 0
        if plan.text is not None and plan.text not in SDK_TEXT:  # a motion: numbers in the SDK's ranges
            word, *numbers = plan.text.split()
            values = [int(n) for n in numbers]
            if word in ("forward", "back", "left", "right", "up", "down"):
                assert 20 <= values[0] <= 300
            elif word in ("cw", "ccw"):
                assert 1 <= values[0] <= 360
            else:
                assert word == "go" and all(abs(v) <= 500 for v in values[:3]) and 10 <= values[3] <= 100
    # a valid command after the garbage is planned as it should be
    ok = safety.Context(flying=True, battery_pct=80.0, state_stale=False, position_m=(1.0, 0.0, 1.0), yaw_rad=0.0,
                        pose_age_s=0.1)  # fmt: skip
    move = drone_pb2.DroneCommand(kind=Kind.KIND_MOVE, direction=Direction.DIRECTION_FORWARD, distance_m=0.5)
    assert safety.plan(move, ok, limits).text == "forward 50"


@FUZZ
@given(st.binary(max_size=300))
def test_any_state_datagram_parses_or_is_refused_by_name(data: bytes) -> None:
    try:
        tello_text.parse_state(data)
    except tello_text.TelloParseError as exc:
        assert str(exc)
    assert tello_text.parse_state(state_datagram(77)).battery_pct == 77.0


# -- the service's command and pose inputs, with a fake drone -----------------------------------------
class FakePort:
    """A connected, landed drone (``TelloPort``); everything it is sent answers ``ok``."""

    drone_id = "0"

    def __init__(self) -> None:
        self.sent: list[str] = []

    def connect(self, state_timeout_s: float = 5.0) -> Reply:
        return Reply("ok", "ok", "command", 0.0)

    def control(self, text: str, timeout_s: float) -> Reply:
        self.sent.append(text)
        return Reply("ok", "ok", text, 0.0)

    def send_no_reply(self, text: str) -> None:
        self.sent.append(text)

    def read(self, text: str, parse: Callable[[str], float], timeout_s: float = 3.0) -> float | None:
        return None

    def latest_state(self) -> tuple[StateSample, float] | None:
        return None

    def next_unit(self, timeout_s: float) -> AccessUnit | None:
        threading.Event().wait(timeout_s)
        return None

    def start_video(self) -> None:
        pass

    def stats(self) -> LinkStats:
        return LinkStats()

    def close(self) -> None:
        pass


@pytest.fixture
def link(make_node: Callable[..., Node]) -> Iterator[tuple[DroneLink, FakePort]]:
    port = FakePort()
    settings_ = DroneLinkSettings(mission_watchdog=False, reconnect_after_stale_s=1e9, video=False)
    dl = DroneLink(make_node(), DroneSpec(), settings_, port)
    yield dl, port
    dl.close()


def test_any_command_gets_an_acknowledgement(link: tuple[DroneLink, FakePort]) -> None:
    dl, port = link

    @LIVE
    @given(commands.filter(lambda c: c.kind != Kind.KIND_EMERGENCY))
    def run(cmd: drone_pb2.DroneCommand) -> None:
        dl.flying = False
        ack = dl._on_command(cmd, "k")
        assert ack.request_id == cmd.request_id and ack.outcome in Outcome.values()
        if ack.outcome != Outcome.OUTCOME_OK:
            assert ack.error  # a refusal names why
        # a landed drone with no state: nothing that moves it may be sent
        moves = {"takeoff", "land", "forward", "back", "left", "right", "up", "down", "cw", "ccw", "go"}
        assert not moves & {s.split()[0] for s in port.sent}

    run()
    ack = dl._on_command(drone_pb2.DroneCommand(kind=Kind.KIND_STREAM_ON, request_id="v"), "k")
    assert ack.outcome == Outcome.OUTCOME_OK and ack.sent == "streamon" and port.sent[-1] == "streamon"


poses = st.one_of(
    st.binary(max_size=120).map(lambda b: _parse_pose(b)).filter(lambda m: m is not None),
    st.builds(
        lambda x, y, z, yaw, lost: tracker_pb2.TrackedPose(
            position_m=common_pb2.Vec3(x=x, y=y, z=z), yaw_rad=yaw, lost=lost
        ),
        weird,
        weird,
        weird,
        weird,
        st.booleans(),
    ),
)


def _parse_pose(b: bytes) -> tracker_pb2.TrackedPose | None:
    try:
        return tracker_pb2.TrackedPose.FromString(b)
    except DecodeError:
        return None


def test_any_pose_leaves_the_geofence_a_finite_pose_or_none(link: tuple[DroneLink, FakePort]) -> None:
    dl, _port = link

    @LIVE
    @given(poses)
    def run(pose: tracker_pb2.TrackedPose) -> None:
        dl._pose = None
        dl._on_pose(pose, "k")
        ctx = dl.context()
        if ctx.position_m is not None:
            assert all(math.isfinite(v) for v in (*ctx.position_m, ctx.yaw_rad or 0.0))
        valid = tracker_pb2.TrackedPose(position_m=common_pb2.Vec3(x=1.5, y=-0.5, z=1.0), yaw_rad=0.25)
        dl._on_pose(valid, "k")
        ctx = dl.context()
        assert ctx.position_m == (1.5, -0.5, 1.0) and ctx.yaw_rad == 0.25

    run()


# -- video: datagrams that are not H.264, from the drone's own address -----------------------------
def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _not_h264(first: bytes) -> bool:
    return not (first.startswith(b"\x00\x00\x01") or first.startswith(b"\x00\x00\x00\x01"))


# a run of datagrams a receiver takes for one unit: full-size ones, then a short one that ends it
garbage_runs = (
    st.tuples(
        st.lists(st.binary(min_size=DATAGRAM_BYTES, max_size=DATAGRAM_BYTES), max_size=2),
        st.binary(min_size=1, max_size=DATAGRAM_BYTES - 1),
    )
    .map(lambda t: [*t[0], t[1]])
    .filter(lambda run: _not_h264(run[0]))
)


def test_garbage_video_datagrams_are_counted_warned_once_and_the_next_unit_arrives(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.WARNING, logger="resight_drone_link.video")
    enc = H264Stream(160, 120, gop=1)
    rng = np.random.default_rng(5)
    units = [enc.encode(rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)) for _ in range(3)]
    assert all(len(u) % DATAGRAM_BYTES for u in units)
    got: list[AccessUnit] = []
    cond = threading.Condition()

    def on_unit(u: AccessUnit) -> None:
        with cond:
            got.append(u)
            cond.notify_all()

    port = _free_udp_port()
    rx = H264Receiver("0", "127.0.0.1", port, on_unit, bind_host="127.0.0.1")
    sent_runs = 0
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:

            @LIVE
            @given(st.lists(garbage_runs, min_size=1, max_size=3), st.integers(0, 2))
            def run(runs: list[list[bytes]], which: int) -> None:
                nonlocal sent_runs
                with cond:
                    n0, g0 = len(got), rx.stats.garbage
                for r in runs:
                    for d in r:
                        tx.sendto(d, ("127.0.0.1", port))
                sent_runs += len(runs)
                unit = units[which]
                for i in range(0, len(unit), DATAGRAM_BYTES):
                    tx.sendto(unit[i : i + DATAGRAM_BYTES], ("127.0.0.1", port))
                with cond:
                    assert cond.wait_for(lambda: len(got) > n0, timeout=5.0), "the unit after the garbage"
                    assert [u.data for u in got[n0:]] == [unit]  # whole, and nothing of the garbage
                assert rx.stats.garbage - g0 == len(runs)

            run()
    finally:
        rx.close()
    assert rx.stats.garbage == sent_runs and [u.seq for u in got] == list(range(1, len(got) + 1))  # no gaps
    warned = [r for r in caplog.records if "not H.264" in r.getMessage()]
    assert len(warned) == 1


# -- state: datagrams to djitellopy's fixed state port, in a network namespace of their own ------------
def state_datagram(bat: int, t: int = 0) -> bytes:
    return (
        "mid:-1;x:0;y:0;z:0;mpry:0,0,0;pitch:1;roll:-2;yaw:30;vgx:0;vgy:0;vgz:0;templ:60;temph:62;"
        f"tof:10;h:0;bat:{bat};baro:1.5;time:{t};agx:0;agy:0;agz:-1000;\r\n"
    ).encode("ascii")


def _netns_ok() -> bool:
    if shutil.which("unshare") is None:
        return False
    return subprocess.run(["unshare", "-rn", "sh", "-c", "ip link set lo up"], capture_output=True).returncode == 0


@pytest.mark.netns
def test_garbage_state_datagrams_and_replies_in_netns() -> None:
    if not _netns_ok():
        pytest.skip("unshare -rn (user + network namespaces) is not available here")
    if importlib.util.find_spec("djitellopy") is None:
        pytest.skip("djitellopy is not installed")
    inner = f"exec {sys.executable} -m pytest -q -x -p no:cacheprovider {HERE / 'netns_garbage_state.py'}"
    r = subprocess.run(
        ["unshare", "-rn", "sh", "-c", f"ip link set lo up; {inner}"],
        env=dict(os.environ, RESIGHT_NETNS="1"),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]


def test_garbage_counts_reach_the_health_counters(make_node: Callable[..., Node]) -> None:
    class CountingPort(FakePort):
        def stats(self) -> LinkStats:
            return LinkStats(bad_datagrams=3, bad_replies=1, state_restarts=2)

        def video_stats(self) -> dict[str, float]:
            return {"video.garbage": 4.0}

    svc = DroneLinkService(
        make_node(),
        DroneLinkSettings(mission_watchdog=False, reconnect_after_stale_s=1e9, video=False),
        lambda _spec, _settings: CountingPort(),
    )
    svc.start()
    try:
        c = svc.health_counters()
    finally:
        svc.close()
    assert (c["link.bad_datagrams"], c["link.bad_replies"], c["link.state_restarts"], c["video.garbage"]) == (
        3,
        1,
        2,
        4,
    )
