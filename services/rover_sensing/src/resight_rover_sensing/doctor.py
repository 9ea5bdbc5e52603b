"""``resight doctor``'s rover checks (see :mod:`resight.doctor`): the base sends feedback on its
serial port, the RGB-D source delivers frames at its rate.

A device that rover_sensing holds (it is alive on the bus) is not opened a second time — a serial line
has two ends, and the simulator's TCP line hands itself to the newest connection: the service's
heartbeat says what the device gives it (the odometry's rate is the base's feedback rate, the
colour-depth frames' rate the source's). Otherwise the check opens the device itself.
"""

from __future__ import annotations

import threading
import time

import serial
from pydantic import ValidationError
from resight.bus import keys
from resight.bus.channels import FifoChannel
from resight.doctor import Check, Context, rate_of
from resight.paths import rover_serial_link
from resight.settings import describe_error
from resight.v1 import rover_pb2

from resight_rover_sensing.base import UgvSerialBase
from resight_rover_sensing.settings import RoverSensingSettings

SIM_CAMERA_HZ = 30.0  # the simulator's RGB-D rate (RESIGHT_SIM_CAMERA_HZ's default)
REALSENSE_HZ = 30.0  # the rate RealSenseSource asks the camera for
ENOUGH = 0.5  # a source delivering less than this share of its rate fails
FIX_BASE = (
    "check the base's power and its USB/UART cable, and that RESIGHT_ROVER_SENSING_SERIAL_PORT names it "
    "(a device such as /dev/ttyUSB0 — this user in the 'dialout' group — or socket://host:port); on the "
    "simulator start the sim (resight up)"
)


def check_base(s: RoverSensingSettings, ctx: Context) -> Check:
    name = f"rover_base/{s.rover_id}"
    if s.base == "none":
        return Check(name, True, "no base configured (RESIGHT_ROVER_SENSING_BASE=none)")
    port = s.serial_port or str(rover_serial_link(s.rover_id))
    health = ctx.health("rover_sensing") if ctx.alive("rover_sensing") else None
    if health is not None:
        hz = rate_of(health, keys.rover_odom(s.rover_id), outgoing=True) or 0.0
        bad = int(health.counters.get("rover_sensing.base_bad_lines", 0))
        detail = f"rover_sensing holds {port}: feedback at {hz:.1f} Hz, {bad} malformed line(s)"
        if hz <= 0.0:
            return Check(name, False, detail, FIX_BASE)
        return Check(name, True, detail)
    try:
        base = UgvSerialBase(port, s.baudrate, max_wheel_mps=s.max_linear_mps)
    except (serial.SerialException, OSError, ValueError) as exc:
        return Check(name, False, f"cannot open {port}: {exc}", FIX_BASE)
    try:
        first = base.wait_feedback(0, ctx.timeout_s)
        if first is None:
            return Check(name, False, f"{port} opened, no feedback within {ctx.timeout_s:g} s", FIX_BASE)
        last, n = first, 1
        until = time.monotonic() + min(1.0, ctx.timeout_s)
        while (fb := base.wait_feedback(last.stamp_ns, max(0.0, until - time.monotonic()))) is not None:
            last, n = fb, n + 1
        hz = (n - 1) / max((last.stamp_ns - first.stamp_ns) * 1e-9, 1e-9) if n > 1 else 0.0
        return Check(name, True, f"{port}: feedback at {hz:.1f} Hz, battery {last.battery_v:.1f} V")
    finally:
        base.close()


def _rates(stamps: list[tuple[float, float]]) -> tuple[float, float]:
    """(rate in the source's own clock, rate in ours) of (source stamp, arrival) pairs, seconds."""
    if len(stamps) < 2:
        return 0.0, 0.0
    src = stamps[-1][0] - stamps[0][0]
    wall = stamps[-1][1] - stamps[0][1]
    n = len(stamps) - 1
    return (n / src if src > 0 else 0.0), (n / wall if wall > 0 else 0.0)


def _sim_frames(ctx: Context, rover_id: str) -> list[tuple[float, float]]:
    """(stamp, arrival) of the simulator's camera frames heard within ``ctx.timeout_s``."""
    assert ctx.node is not None
    stamps: list[tuple[float, float]] = []
    lock = threading.Lock()

    def on_frame(msg: rover_pb2.RgbdFrame, _key: str) -> None:
        with lock:
            stamps.append((msg.header.stamp_ns * 1e-9, time.monotonic()))

    ch = ctx.node.subscribe(keys.sim_camera(rover_id), rover_pb2.RgbdFrame, on_frame, channel=FifoChannel(256))
    time.sleep(ctx.timeout_s)  # a rate is counted over a stated window
    ctx.node.unsubscribe(ch)
    with lock:
        return list(stamps)


def check_rgbd(s: RoverSensingSettings, ctx: Context) -> Check:
    """The source's frames per second in its own clock (the simulator's: simulated time, stamped on
    each frame) against its rate; the rate in this host's clock beside it (a simulator behind real
    time delivers its 30 Hz of simulated time more slowly)."""
    name = f"rgbd/{s.rover_id}"
    if s.source == "tum":
        return Check(name, True, f"TUM folder {s.tum_dir}, played at {s.tum_rate_hz:g} Hz")
    want = SIM_CAMERA_HZ if s.source == "sim" else REALSENSE_HZ
    health = ctx.health("rover_sensing") if ctx.alive("rover_sensing") else None
    if s.source == "realsense" and health is not None:
        hz = wall_hz = rate_of(health, keys.rover_rgbd(s.rover_id), outgoing=True) or 0.0
        where = "RealSense (held by rover_sensing)"
    elif s.source == "realsense":
        from resight_rover_sensing.sources import RealSenseSource

        try:
            cam = RealSenseSource()
        except RuntimeError as exc:
            return Check(
                name, False, f"RealSense: {exc}", "connect the camera to a USB 3 port; pip install pyrealsense2"
            )
        frames: list[tuple[float, float]] = []
        try:
            t0 = time.monotonic()
            while time.monotonic() - t0 < ctx.timeout_s:
                if (sample := cam.read(0.5)) is not None:
                    frames.append((sample.stamp_s, time.monotonic()))
        finally:
            cam.close()
        hz, wall_hz = _rates(frames)
        where = f"RealSense ({len(frames)} frames in {ctx.timeout_s:g} s)"
    else:
        if ctx.node is None:
            return Check(
                name,
                False,
                "the simulator's camera comes over the bus, and no router answers",
                "fix the router check first",
            )
        frames = _sim_frames(ctx, s.rover_id)
        hz, wall_hz = _rates(frames)
        where = f"simulator camera ({keys.sim_camera(s.rover_id)}, {len(frames)} frames in {ctx.timeout_s:g} s)"
    detail = f"{where}: {hz:.1f} Hz of {want:g} in its clock, {wall_hz:.1f} Hz in ours"
    if hz < ENOUGH * want:
        fix = (
            "start the simulator (resight up) and check its load (resight status: the sim's cpu%)"
            if s.source == "sim"
            else "use a USB 3 port and cable (USB 2 halves the RealSense's rate) and nothing else reading the camera"
        )
        return Check(name, False, detail + f": below {ENOUGH * want:g} Hz", fix)
    return Check(name, True, detail)


def checks(ctx: Context) -> list[Check]:
    try:
        s = RoverSensingSettings()
    except ValidationError as exc:
        return [Check("rover", False, describe_error(exc, "RESIGHT_ROVER_SENSING_"), "correct the setting named")]
    return [check_base(s, ctx), check_rgbd(s, ctx)]
