"""``resight doctor --json`` (issue 15, item 6) against the simulator's real device endpoints: the Tello
emulator on a loopback UDP port, the UGV base on a TCP serial line, a router, the services' heartbeats
(the runtime's own Heartbeat) and a camera stream on the bus. Every check passes; then, with a device
missing (nothing at the drone's or the base's address, a service gone, a host's clock 2 s ahead, a
disk too small), the check that fails names it.

About 20 s (the simulator's build ~10 s on a loaded machine, each doctor run ~3 s of listening)."""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from resight.bus import keys
from resight.bus.channels import FifoChannel
from resight.bus.node import Node
from resight.cli import main
from resight.launcher.profiles import PROFILES
from resight.runtime import Heartbeat
from resight.testing import bus as tbus
from resight.v1 import common_pb2, health_pb2, rover_pb2


@dataclass
class Devices:
    router: tbus.Router
    prefix: str
    tello_port: int
    serial_url: str
    battery_pct: Callable[[], float] = lambda: float("nan")  # the simulated drone's, now


@pytest.fixture(scope="module")
def devices() -> Iterator[Devices]:
    from resight_sim.lockstep import SimConfig, Simulation
    from resight_sim.realtime import RealtimeRunner
    from resight_sim.tello.emulator import TelloEmulator
    from resight_sim.ugv import TcpLink, UgvBase

    sim = Simulation(SimConfig(seed=5, drones=1))
    sim.step(1e-3)
    runner = RealtimeRunner(sim)
    emu = TelloEmulator(runner, "0", "127.0.0.1", 0, render_hz=1.0)
    link = TcpLink("127.0.0.1", 0)
    base = UgvBase(runner, serial=link)
    runner.start()
    emu.start()
    base.start()
    try:
        with tbus.open_router() as router:

            def battery_pct() -> float:
                with runner.lock:
                    return float(sim.drone("0").battery_pct)

            yield Devices(router, tbus.unique_prefix("doctor"), emu.port, link.name, battery_pct)
    finally:
        base.close()
        emu.close()
        runner.close()


class Services:
    """Every sim-profile service's liveliness token and 1 Hz heartbeat, a 30 Hz stream on the
    simulator's camera key and the rover's odometry at 15 Hz (what rover_sensing publishes from the
    base's feedback: in every heartbeat of this node), and (``skewed``) heartbeats of another host whose
    clock is 2 s ahead."""

    def __init__(self, d: Devices, skip: tuple[str, ...] = (), skewed: bool = False) -> None:
        settings = tbus.client_settings(d.router.endpoint, d.prefix)
        self.node = Node(settings)
        self.rover = Node(settings)  # rover_sensing's own: a heartbeat's rates are its node's
        self._stop = threading.Event()
        self._skewed = skewed
        self._camera = self.node.publisher(keys.sim_camera("0"), rover_pb2.RgbdFrame)
        self._odom = self.rover.publisher(keys.rover_odom("0"), rover_pb2.WheelOdometry)
        self._health = self.node.publisher(keys.health("renderer", "b"), health_pb2.ServiceHealth)
        self.beats = [
            Heartbeat(self.rover if s == "rover_sensing" else self.node, s, "0")
            for s in PROFILES["sim"]
            if s not in skip
        ]
        for b in self.beats:
            b.start()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        if "rover_sensing" not in skip:  # a heartbeat that has seen the odometry's rate (a running service)
            seen = threading.Event()

            def on_health(h: health_pb2.ServiceHealth, _key: str) -> None:
                if h.service == "rover_sensing" and any(r.rate_hz > 0 and r.key.endswith("/odom") for r in h.rates):
                    seen.set()

            ch = self.node.subscribe(keys.HEALTH_ALL, health_pb2.ServiceHealth, on_health, channel=FifoChannel(64))
            ok = seen.wait(10.0)
            self.node.unsubscribe(ch)
            if not ok:
                self.close()
                pytest.fail("no heartbeat of rover_sensing with the odometry's rate within 10 s")

    def _run(self) -> None:
        n, t0_ns = 0, time.time_ns()
        while not self._stop.wait(1 / 30):
            # a source with its own 30 Hz clock (the simulator's), whatever the pace of this thread
            stamp = t0_ns + n * 1_000_000_000 // 30
            self._camera.put(rover_pb2.RgbdFrame(header=common_pb2.Header(stamp_ns=stamp, frame_id="x")))
            n += 1
            if n % 2 == 0:
                self._odom.put(rover_pb2.WheelOdometry(header=common_pb2.Header(stamp_ns=time.time_ns())))
            if self._skewed and n % 6 == 0:
                self._health.put(
                    health_pb2.ServiceHealth(
                        header=common_pb2.Header(stamp_ns=time.time_ns() + 2_000_000_000),
                        service="renderer",
                        instance="b",
                        host="ground-b",
                    )
                )

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        for b in self.beats:
            b.close()
        self.node.close()
        self.rover.close()


def doctor(
    d: Devices,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
    *extra: str,
    tello_port: int | None = None,
    serial_url: str | None = None,
) -> tuple[int, dict[str, dict[str, Any]]]:
    monkeypatch.setenv("RESIGHT_BUS_CONNECT", d.router.endpoint)
    monkeypatch.setenv("RESIGHT_BUS_KEY_PREFIX", d.prefix)
    monkeypatch.setenv("RESIGHT_DATA_DIR", str(tmp_path))
    port = d.tello_port if tello_port is None else tello_port
    monkeypatch.setenv("RESIGHT_DRONE_LINK_DRONES", json.dumps([{"id": "0", "host": "127.0.0.1", "port": port}]))
    monkeypatch.setenv("RESIGHT_ROVER_SENSING_SERIAL_PORT", serial_url or d.serial_url)
    capsys.readouterr()
    rc = main(["doctor", "--json", "--wait", "1.5", "--timeout", "1.5", *extra])
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1, out  # exactly one JSON object
    doc = json.loads(out[0])
    assert all(set(c) == {"name", "ok", "detail", "fix"} for c in doc["checks"]), doc
    assert doc["ok"] == all(c["ok"] for c in doc["checks"])
    return rc, {c["name"]: c for c in doc["checks"]}


def test_every_check_passes_on_the_simulator(
    devices: Devices, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    services = Services(devices)
    try:
        before = devices.battery_pct()
        rc, checks = doctor(devices, monkeypatch, capsys, tmp_path)
        after = devices.battery_pct()
    finally:
        services.close()
    failed = {n: c for n, c in checks.items() if not c["ok"]}
    assert rc == 0 and failed == {}, failed
    assert list(checks) == ["router", "services", "clock", "tello/0", "rover_base/0", "rgbd/0", "map_disk"]
    # what the emulated Tello says of itself: SDK 20, SNR 90 and the simulated battery's whole percent
    detail = checks["tello/0"]["detail"]
    assert detail.startswith(f"udp 127.0.0.1:{devices.tello_port}: SDK 20, battery ") and detail.endswith(
        " %, Wi-Fi SNR 90"
    )
    assert int(after) <= int(detail.split("battery ")[1].split(" %")[0]) <= int(before), (before, detail, after)
    # rover_sensing is alive: its base is judged from its heartbeat, the serial line left to it
    assert checks["rover_base/0"]["detail"].startswith(f"rover_sensing holds {devices.serial_url}: feedback at ")
    assert socket.gethostname() in checks["clock"]["detail"]
    assert str(tmp_path / "map_store.sqlite") in checks["map_disk"]["detail"]
    assert " 30.0 Hz of 30 in its clock, " in checks["rgbd/0"]["detail"], checks["rgbd/0"]


def test_a_missing_device_fails_the_check_that_names_it(
    devices: Devices, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    nothing = tbus.free_port()  # neither a UDP nor a TCP listener there
    services = Services(devices, skip=("mission", "rover_sensing"), skewed=True)
    try:
        rc, checks = doctor(
            devices,
            monkeypatch,
            capsys,
            tmp_path,
            "--min-free-gb",
            "1e9",
            tello_port=nothing,
            serial_url=f"socket://127.0.0.1:{nothing}",
        )
    finally:
        services.close()
    assert rc == 1
    failed = sorted(n for n, c in checks.items() if not c["ok"])
    assert failed == ["clock", "map_disk", "rover_base/0", "services", "tello/0"], checks
    assert f"udp 127.0.0.1:{nothing}" in checks["tello/0"]["detail"]
    assert f"socket://127.0.0.1:{nothing}" in checks["rover_base/0"]["detail"]
    assert checks["services"]["detail"].startswith("not visible on the bus: rover_sensing, mission ")
    clock = checks["clock"]["detail"]
    ahead_ms = float(clock.split("ground-b ")[1].split(" ms")[0])
    assert 1950.0 < ahead_ms <= 2000.0 and clock.endswith("off: ground-b"), clock  # 2 s less the delivery
    assert all(checks[n]["fix"] for n in failed)
    assert checks["router"]["ok"] and checks["rgbd/0"]["ok"]


def test_without_a_router_the_rover_devices_are_opened_directly(
    devices: Devices, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    gone = Devices(
        tbus.Router(devices.router.session, tbus.free_port()), devices.prefix, devices.tello_port, devices.serial_url
    )
    rc, checks = doctor(gone, monkeypatch, capsys, tmp_path, "--profile", "rover")
    assert rc == 1
    assert list(checks) == ["router", "services", "clock", "tello/0", "rover_base/0", "rgbd/0"]
    assert not checks["router"]["ok"] and f"tcp/127.0.0.1:{gone.router.port}" in checks["router"]["detail"]
    assert [checks[n]["ok"] for n in ("services", "clock", "rgbd/0")] == [False, False, False]
    # no rover_sensing holds the base: the check opens the simulator's line and hears its 20 Hz feedback
    base = checks["rover_base/0"]
    assert base["ok"] and base["detail"].startswith(f"{devices.serial_url}: feedback at "), base
    hz = float(base["detail"].split("feedback at ")[1].split(" Hz")[0])
    assert 10.0 < hz < 30.0, base
    assert checks["tello/0"]["ok"], checks["tello/0"]
