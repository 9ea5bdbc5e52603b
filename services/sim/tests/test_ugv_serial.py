"""pyserial drives the simulated rover base (Waveshare UGV JSON) over its pseudo-terminal and over TCP."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
import serial
from resight_sim.lockstep import SimConfig, Simulation
from resight_sim.realtime import RealtimeRunner
from resight_sim.ugv import TcpLink, UgvBase
from resight_sim.world import World


def _latest(port: serial.SerialBase) -> dict[str, float]:
    port.reset_input_buffer()
    port.readline()  # maybe a partial line
    return _feedback(port, 2)[-1]


def _feedback(port: serial.SerialBase, n: int) -> list[dict[str, float]]:
    out = []
    while len(out) < n:
        line = port.readline()
        assert line, "no feedback from the base"
        out.append(json.loads(line))
    return out


def test_pyserial_drives_the_base(world: World, tmp_path: Path) -> None:
    sim = Simulation(SimConfig(seed=3, drones=0), world=world)
    runner = RealtimeRunner(sim, time_scale=1.0)
    link = tmp_path / "rover-0.tty"
    base = UgvBase(runner, link, feedback_hz=20.0)
    runner.start()
    base.start()
    try:
        port = serial.Serial(str(link), 115200, timeout=2.0)
        port.reset_input_buffer()
        t0 = time.monotonic()
        fb = _feedback(port, 10)
        rate = 10 / (time.monotonic() - t0)
        assert all(f["T"] == 1001 and set(f) == {"T", "L", "R", "odl", "odr", "r", "p", "y", "v"} for f in fb)
        assert 10 < rate < 40  # about 20 Hz
        port.write(b'this is not json\n{"T":1,"L":"fast","R":0.1}\n[1,2]\n')
        for _ in range(8):  # renew faster than the 1 s watchdog
            port.write(b'{"T":1,"L":0.3,"R":0.3}\n')
            time.sleep(0.2)
        fb = _latest(port)
        assert abs(fb["L"] - 0.3) < 0.02 and abs(fb["R"] - 0.3) < 0.02
        with runner.lock:
            x, odl = sim.rover.x, sim.rover.odometer_left_m
        assert 0.25 < x < 0.6  # ~1.6 s at 0.3 m/s minus ramp-up
        assert abs(fb["odl"] - odl) < 0.05 and abs(odl - x) < 0.05  # metres, with drift
        assert base.garbage_lines == 3 and base.commands >= 8
        time.sleep(1.6)  # no renewal: the base stops
        fb = _latest(port)
        assert fb["L"] == 0.0 and fb["R"] == 0.0
        port.close()
    finally:
        base.close()
        runner.close()
    assert not link.exists()


def test_pyserial_drives_the_base_over_tcp(world: World) -> None:
    """``socket://`` on 127.0.0.1: the same feedback and commands as on the pty; a second connection
    takes the line over (the first is hung up), as a replugged cable would."""
    sim = Simulation(SimConfig(seed=3, drones=0), world=world)
    runner = RealtimeRunner(sim, time_scale=1.0)
    tcp = TcpLink("127.0.0.1", 0)
    base = UgvBase(runner, feedback_hz=20.0, serial=tcp)
    assert base.device == f"socket://127.0.0.1:{tcp.port}" and base.link is None
    runner.start()
    base.start()
    try:
        port = serial.serial_for_url(base.device, timeout=2.0)
        fb = _feedback(port, 5)
        assert all(f["T"] == 1001 and set(f) == {"T", "L", "R", "odl", "odr", "r", "p", "y", "v"} for f in fb)
        port.write(b"garbage\n")
        for _ in range(8):
            port.write(b'{"T":13,"X":0.25,"Z":0.0}\n')  # linear / angular speed
            time.sleep(0.2)
        fb = _latest(port)
        assert abs(fb["L"] - 0.25) < 0.02 and abs(fb["R"] - 0.25) < 0.02
        with runner.lock:
            x, odl = sim.rover.x, sim.rover.odometer_left_m
        assert 0.2 < x < 0.5 and abs(fb["odl"] - odl) < 0.05
        assert base.garbage_lines == 1 and base.commands >= 8 and tcp.connections == 1

        second = serial.serial_for_url(base.device, timeout=2.0)
        assert _feedback(second, 3)[-1]["T"] == 1001
        assert tcp.connections == 2
        port.timeout = 0.5
        with pytest.raises(serial.SerialException, match="disconnected"):  # the first was hung up
            for _ in range(40):
                port.read(4096)
        second.write(b'{"T":0}\n')
        time.sleep(0.3)
        assert _latest(second)["L"] == 0.0
        port.close()
        second.close()
    finally:
        base.close()
        runner.close()
