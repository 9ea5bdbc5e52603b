"""Garbage into rover_sensing (issue 16, item 6): lines on the serial base that are no UGV message (a pty,
the real pyserial driver), RGB-D frames, drive commands and resets of the right type with arbitrary
content. Only ``ValueError`` naming the problem comes out of the pure parts, every bad line is counted
once and warned about once, the service answers every command, and valid input after the garbage is
still handled as it should be (feedback reaches the odometry, a valid frame becomes the right sample)."""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Callable, Iterator

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from resight import geometry
from resight.bus.node import Node
from resight.testing import garbage as g
from resight.v1 import rover_pb2
from resight_rover_sensing.base import BaseFeedback, UgvSerialBase, parse_feedback
from resight_rover_sensing.odometry import WheelOdometer
from resight_rover_sensing.service import RoverSensingService
from resight_rover_sensing.settings import RoverSensingSettings
from resight_rover_sensing.sources import RgbdSample, sample_from_frame

FUZZ = settings(max_examples=200, deadline=None, database=None, derandomize=True)
LIVE = settings(
    max_examples=40, deadline=None, database=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
FIELDS = ("L", "R", "odl", "odr", "r", "p", "y", "v")


def feedback_line(odl: float, odr: float) -> bytes:
    return json.dumps(
        {"T": 1001, "L": 0.1, "R": 0.1, "odl": odl, "odr": odr, "r": 0, "p": 0, "y": 5, "v": 12.1}
    ).encode()


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.integers(10**300, 10**310) | g.weird_floats | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=3), inner, max_size=3),
    max_leaves=8,
)


@st.composite
def feedback_like(draw: st.DrawFn) -> bytes:
    """A T=1001 line with some fields missing or of any JSON value (huge ints, NaN, strings, lists)."""
    msg: dict[str, object] = {"T": draw(st.sampled_from([1001, 1001.0, "1001", True, None, 1002]))}
    for k in FIELDS:
        if draw(st.integers(0, 3)):
            msg[k] = draw(json_values) if draw(st.booleans()) else draw(st.floats(-20, 20))
    return json.dumps(msg).encode()


lines = st.one_of(
    st.binary(max_size=200),
    feedback_like(),
    st.builds(lambda v: json.dumps(v).encode(), json_values),
    st.sampled_from([b"[" * 5000, b"{" * 3000, b'{"T":1001' + b"9" * 5000 + b"}", b"\xff\xfe{}", b"null", b"{}"]),
    st.integers(1, 60).map(lambda n: feedback_line(0.5, 0.5)[:n]),  # truncated
)


@FUZZ
@given(lines)
def test_any_line_is_feedback_another_message_or_refused_by_name(line: bytes) -> None:
    try:
        fb = parse_feedback(line, 7)
    except ValueError as exc:
        assert str(exc)
    else:
        if fb is not None:
            assert all(math.isfinite(v) for v in (fb.left_mps, fb.left_distance_m, fb.yaw_rad, fb.battery_v))
    fb = parse_feedback(feedback_line(1.5, 1.25), 9)
    assert fb is not None and (fb.left_distance_m, fb.right_distance_m) == (1.5, 1.25)
    assert fb.yaw_rad == pytest.approx(math.radians(5))


def _bad(line: bytes) -> bool:
    """Whether the driver must count ``line``: it is not empty and is no UGV message (another message
    of the base is ignored, not counted)."""
    s = line.strip()
    if not s:
        return False
    try:
        parse_feedback(s, 0)
    except ValueError:
        return True
    return False


@pytest.fixture
def pty_base() -> Iterator[tuple[UgvSerialBase, int]]:
    """The real driver on the slave end of a pty; the test writes the base's lines to the master."""
    master, slave = os.openpty()
    base = UgvSerialBase(os.ttyname(slave))
    try:
        yield base, master
    finally:
        base.close()
        os.close(master)
        os.close(slave)


def test_garbage_lines_on_the_serial_base(
    pty_base: tuple[UgvSerialBase, int], caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.WARNING, logger="resight_rover_sensing.base")
    base, master = pty_base
    odo = WheelOdometer(0.26)
    step = 0
    last = 0

    def valid() -> BaseFeedback:
        """One feedback line 1 cm further on both wheels; returns it as the driver delivered it."""
        nonlocal step, last
        step += 1
        os.write(master, feedback_line(0.01 * step, 0.01 * step) + b"\n")
        fb = base.wait_feedback(last, 5.0)
        assert fb is not None, f"no feedback after the garbage (bad_lines {base.bad_lines})"
        last = fb.stamp_ns
        odo.update(fb.left_distance_m, fb.right_distance_m)
        return fb

    valid()
    counted = 0

    @LIVE
    @given(
        st.lists(lines.map(lambda b: b.replace(b"\n", b" ")).filter(lambda b: len(b) < 4000), min_size=1, max_size=5)
    )
    def run(batch: list[bytes]) -> None:
        nonlocal counted
        bad0 = base.bad_lines
        for line in batch:
            os.write(master, line + b"\n")
        fb = valid()  # the next feedback is the valid line after the garbage, none of the garbage
        assert (fb.left_distance_m, fb.right_distance_m) == (pytest.approx(0.01 * step), pytest.approx(0.01 * step))
        want = sum(_bad(line) for line in batch)
        assert base.bad_lines - bad0 == want
        counted += want

    run()
    assert counted >= 20 and base.bad_lines == counted
    # every valid line reached the odometry: 1 cm a line, straight ahead
    assert odo.T_world_base[0, 3] == pytest.approx(0.01 * (step - 1), abs=1e-9) and abs(odo.T_world_base[1, 3]) < 1e-9
    warned = [r for r in caplog.records if "malformed line" in r.getMessage()]
    assert len(warned) == 1


@FUZZ
@given(g.rgbd_frames())
def test_any_rgbd_frame_becomes_a_sample_or_is_refused_by_name(msg: rover_pb2.RgbdFrame) -> None:
    try:
        s = sample_from_frame(msg)
    except ValueError as exc:
        assert str(exc)
    else:
        assert s.rgb.shape == (msg.intrinsics.height, msg.intrinsics.width, 3)
        assert np.all(np.isfinite(s.depth_m))
        # republished as it came when it can be, and then what re-encoding the arrays would give
        for img, arr, enc in ((s.color_msg(), s.rgb, "rgb8"), (s.depth_msg(), s.depth_raw, "16UC1")):
            again = geometry.image_msg(arr, enc)
            assert (img.width, img.height, img.encoding, img.step, img.data) == (
                again.width,
                again.height,
                again.encoding,
                again.step,
                again.data,
            )
    s = sample_from_frame(g.valid_rgbd_frame(depth_mm=1500))
    assert s.rgb.shape == (6, 8, 3) and float(s.depth_m[3, 4]) == pytest.approx(1.5)
    assert s.color_image is not None and s.depth_image is not None  # a raw frame passes through


# -- the service's queryables: drive commands and resets --------------------------------------------
class RecordingBase:
    """A ``RoverBasePort`` that records the wheel speeds it is sent and never sends feedback."""

    def __init__(self) -> None:
        self.speeds: list[tuple[float, float]] = []

    def set_wheel_speeds(self, left_mps: float, right_mps: float) -> None:
        self.speeds.append((left_mps, right_mps))

    def stop(self) -> None:
        self.speeds.append((0.0, 0.0))

    def latest(self) -> BaseFeedback | None:
        return None

    def wait_feedback(self, after_ns: int, timeout_s: float) -> BaseFeedback | None:
        return None

    def close(self) -> None:
        pass


class NoFrames:
    exhausted = False

    def read(self, timeout_s: float) -> RgbdSample | None:
        return None

    def close(self) -> None:
        pass


@pytest.fixture
def service(make_node: Callable[..., Node]) -> Iterator[tuple[RoverSensingService, RecordingBase]]:
    base = RecordingBase()
    svc = RoverSensingService(make_node(), RoverSensingSettings(), source=NoFrames(), base=base)
    svc.start()
    yield svc, base
    svc.close()


commands = st.one_of(
    g.parsed(rover_pb2.RoverCommand),
    st.builds(
        rover_pb2.RoverCommand, linear_mps=g.weird_floats, angular_radps=g.weird_floats, duration_s=g.weird_floats
    ),
)
resets = st.one_of(
    g.parsed(rover_pb2.RoverReset),
    st.builds(rover_pb2.RoverReset, rover_id=st.sampled_from(["", "0", "1"]), T_world_base=g.poses()),
)


def test_any_drive_command_or_reset_is_answered(service: tuple[RoverSensingService, RecordingBase]) -> None:
    svc, base = service
    limit = svc.s.max_linear_mps + svc.s.max_angular_radps * svc.s.track_m / 2

    @LIVE
    @given(commands, resets)
    def run(cmd: rover_pb2.RoverCommand, reset: rover_pb2.RoverReset) -> None:
        n = len(base.speeds)
        ack = svc._on_command(cmd, "k")
        assert ack.accepted != bool(ack.error)  # refused with a reason, or accepted
        for left, right in base.speeds[n:]:
            assert math.isfinite(left) and math.isfinite(right) and max(abs(left), abs(right)) <= limit + 1e-9
        rack = svc._on_reset(reset, "k")
        assert rack.accepted != bool(rack.error)
        with svc._lock:
            assert np.all(np.isfinite(svc.pipeline.localizer.T_world_base))  # an accepted reset is a real pose

    run()
    # valid after the garbage: a reset to (1, 2) and a drive at 0.2 m/s
    T = np.eye(4)
    T[:2, 3] = (1.0, 2.0)
    assert svc._on_reset(rover_pb2.RoverReset(T_world_base=geometry.T_to_pose(T)), "k").accepted
    with svc._lock:
        assert svc.pipeline.localizer.T_world_base[:2, 3] == pytest.approx((1.0, 2.0))
    ack = svc._on_command(rover_pb2.RoverCommand(linear_mps=0.2, duration_s=0.5), "k")
    assert ack.accepted and base.speeds[-1] == pytest.approx((0.2, 0.2))
