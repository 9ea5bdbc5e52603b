"""deploy/ (systemd units, Zenoh configs, env.example) agrees with the launcher's services.

The Zenoh configs are loaded by Zenoh itself, and the ground config is used for real to join a second
router. compose.yaml and the Dockerfile: tests/deploy (their files) and `make compose-test` (the stack).
"""

from __future__ import annotations

import configparser
import re
import threading
from pathlib import Path

import pytest
import yaml
import zenoh
from resight.bus import keys
from resight.bus.node import Node
from resight.launcher import cli_up
from resight.launcher.profiles import PROFILES, SERVICES
from resight.testing.bus import Router, client_settings, endpoint, free_port, wait_until
from resight.v1 import drone_pb2

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"


def _unit(name: str) -> configparser.ConfigParser:
    path = DEPLOY / "systemd" / f"resight-{name}.service"
    assert path.is_file(), f"no systemd unit {path.name}"
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    cp.optionxform = str  # type: ignore[assignment,method-assign]
    cp.read_string(path.read_text())
    return cp


def test_systemd_unit_per_service() -> None:
    for name, spec in SERVICES.items():
        unit = _unit(name)
        assert unit["Service"]["ExecStart"].split() == ["/opt/resight/.venv/bin/python", "-m", spec.module]
        assert unit["Service"]["KillSignal"] == "SIGTERM"
        assert "resight-router.service" in unit["Unit"]["After"]
        text = (DEPLOY / "systemd" / f"resight-{name}.service").read_text()
        assert "Environment=RESIGHT_BUS_MODE=client" in text
        assert "Environment=RESIGHT_BUS_CONNECT=tcp/127.0.0.1:7447" in text
    router = _unit("router")
    assert router["Service"]["ExecStart"].endswith("resight up --router-only")
    extra = {p.name for p in (DEPLOY / "systemd").glob("resight-*.service")} - {
        f"resight-{n}.service" for n in [*SERVICES, "router"]
    }
    assert extra == set(), f"units of services the launcher does not know: {extra}"


def test_env_example_names_real_settings() -> None:
    text = (DEPLOY / "env.example").read_text()
    names = set(re.findall(r"^#?\s*(RESIGHT_[A-Z_]+)=", text, re.M))
    assert {"RESIGHT_ROUTER_CONFIG_FILE", "RESIGHT_ROUTER_CONNECT", "RESIGHT_BUS_CONNECT"} <= names
    assert "RESIGHT_BUS_CONFIG_FILE" not in names  # would be applied to every service, not just the router


@pytest.mark.parametrize("name", ["rover", "ground"])
def test_zenoh_configs_load_and_default_to_loopback(name: str) -> None:
    conf = zenoh.Config.from_file(str(DEPLOY / "zenoh" / f"{name}.json5"))
    assert conf.get_json("mode") == '"router"'
    assert conf.get_json("scouting/multicast/enabled") == "false"
    listen = yaml.safe_load(conf.get_json("listen/endpoints"))
    assert listen and all(e.startswith("tcp/127.0.0.1:") for e in listen), listen
    assert yaml.safe_load(conf.get_json("connect/endpoints")) == []


def test_no_real_lan_address_as_a_default() -> None:
    ipv4 = re.compile(r"\b(\d{1,3})\.(\d{1,3})\.(\d{1,3})\.(\d{1,3})\b")
    files = [ROOT / "compose.yaml", *DEPLOY.rglob("*")]
    for path in files:
        if not path.is_file():
            continue
        for m in ipv4.finditer(path.read_text()):
            assert m.group(1) == "127" or m.group(0) == "0.0.0.0", f"{path.name}: address {m.group(0)}"


def test_ground_router_joins_the_rover_router(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """The ground config for real: its router connects to a 'rover' router given by RESIGHT_ROUTER_CONNECT;
    a client of the ground router hears a client of the rover router."""
    from resight.testing.bus import open_router

    with open_router() as rover:
        ground_port = free_port()
        monkeypatch.setenv("RESIGHT_ROUTER_CONFIG_FILE", str(DEPLOY / "zenoh" / "ground.json5"))
        monkeypatch.setenv("RESIGHT_ROUTER_LISTEN", endpoint(ground_port))
        monkeypatch.setenv("RESIGHT_ROUTER_CONNECT", rover.endpoint)
        settings = cli_up.router_settings(None, None)
        conf = settings.zenoh_config()
        assert yaml.safe_load(conf.get_json("connect/endpoints")) == [rover.endpoint]
        assert yaml.safe_load(conf.get_json("listen/endpoints")) == [endpoint(ground_port)]
        ground = zenoh.open(conf)
        try:
            _exchange(rover, Router(ground, ground_port))
        finally:
            ground.close()  # type: ignore[no-untyped-call]


def _exchange(rover: Router, ground: Router) -> None:
    on_rover = Node(client_settings(rover.endpoint))
    on_ground = Node(client_settings(ground.endpoint))
    try:
        got: list[float] = []
        done = threading.Event()

        def on_state(m: drone_pb2.DroneState, _k: str) -> None:
            got.append(m.height_m)
            done.set()

        key = keys.drone_state("deploy_test")
        on_ground.subscribe(key, drone_pb2.DroneState, on_state)
        pub = on_rover.publisher(key, drone_pb2.DroneState, sensor=False)

        def sent() -> bool:
            pub.put(drone_pb2.DroneState(drone_id="deploy_test", height_m=1.75))
            return done.wait(0.1)

        assert wait_until(sent, 10.0), "the ground router never heard the rover's router"
        assert got[0] == 1.75
    finally:
        on_rover.close()
        on_ground.close()


def test_profiles_only_name_known_services() -> None:
    for profile, names in PROFILES.items():
        assert set(names) <= set(SERVICES), profile
