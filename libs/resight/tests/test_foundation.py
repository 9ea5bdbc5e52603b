"""Keys, channels and bus settings: the parts every service leans on."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest
from pydantic import ValidationError
from resight.bus import keys
from resight.bus.channels import Closed, FifoChannel, RingChannel
from resight.settings import BusSettings


def test_keys_are_rooted_and_validated() -> None:
    assert keys.rover_rgbd("0") == "resight/rover/0/rgbd"
    assert keys.drone_cmd("tello-2") == "resight/drone/tello-2/cmd"
    assert keys.alive("tracker", "0") == "resight/alive/tracker/0"
    assert keys.parse_alive("resight/alive/map_store/a.1") == ("map_store", "a.1")
    assert keys.echo("e1", "out") == "resight/test/echo/e1/out"
    for bad in ("a/b", "*", "", "x y"):
        with pytest.raises(keys.KeyError_):
            keys.drone_state(bad)
    with pytest.raises(keys.KeyError_):
        keys.parse_alive("resight/health/x/0")
    assert keys.with_prefix("t_1", keys.MAP_QUERY) == "t_1/resight/map/query"


def test_ring_channel_drops_oldest() -> None:
    ch: RingChannel[int] = RingChannel(3)
    for i in range(5):
        assert ch.put(i)
    assert ch.dropped == 2 and ch.accepted == 5
    assert [ch.get(0), ch.get(0), ch.get(0)] == [2, 3, 4]
    assert ch.get(0.01) is None


def test_fifo_channel_refuses_when_full_and_drains_after_close() -> None:
    ch: FifoChannel[str] = FifoChannel(2)
    assert ch.put("a") and ch.put("b")
    assert not ch.put("c")
    assert ch.dropped == 1
    ch.close()
    assert not ch.put("d")
    assert ch.get() == "a" and ch.get() == "b"
    with pytest.raises(Closed):
        ch.get()
    with pytest.raises(ValueError, match="capacity must be >= 1"):
        FifoChannel(0)


def test_channel_get_wakes_on_put() -> None:
    ch: RingChannel[int] = RingChannel(1)
    got: list[int | None] = []
    t = threading.Thread(target=lambda: got.append(ch.get(5.0)))
    t.start()
    ch.put(42)
    t.join(5.0)
    assert got == [42]


def test_bus_settings_from_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RESIGHT_BUS_CONNECT", "tcp/127.0.0.1:7001, tcp/127.0.0.1:7002")
    monkeypatch.setenv("RESIGHT_BUS_LISTEN", "")
    s = BusSettings()
    assert s.connect == ["tcp/127.0.0.1:7001", "tcp/127.0.0.1:7002"] and s.listen == []
    monkeypatch.setenv("RESIGHT_BUS_CONNECT", '["tcp/127.0.0.1:7003"]')
    assert BusSettings().connect == ["tcp/127.0.0.1:7003"]
    conf = BusSettings().zenoh_config()
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7003"]
    assert conf.get_json("scouting/multicast/enabled") == "false"


@pytest.mark.parametrize("value", ["tcp/127.0.0.1", "127.0.0.1:7447", "tcp/:7447", "tcp/host:70000"])
def test_bad_endpoint_names_the_setting(monkeypatch: pytest.MonkeyPatch, value: str) -> None:
    monkeypatch.setenv("RESIGHT_BUS_CONNECT", value)
    with pytest.raises(ValidationError, match="RESIGHT_BUS_CONNECT: unparsable Zenoh endpoint"):
        BusSettings()


def test_router_defaults_to_loopback_and_config_file_endpoints_stand(tmp_path: Path) -> None:
    conf = BusSettings(mode="router", connect=[]).zenoh_config()
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "router", listen: { endpoints: ["tcp/127.0.0.1:9123"] } }')
    from_file = BusSettings(mode="router", config_file=f).zenoh_config()
    assert json.loads(from_file.get_json("listen/endpoints")) == ["tcp/127.0.0.1:9123"]
    overridden = BusSettings(mode="router", config_file=f, listen=["tcp/127.0.0.1:9124"]).zenoh_config()
    assert json.loads(overridden.get_json("listen/endpoints")) == ["tcp/127.0.0.1:9124"]
    with pytest.raises(ValidationError, match="RESIGHT_BUS_CONFIG_FILE: no such file"):
        BusSettings(config_file=tmp_path / "missing.json5")


def test_describe_error_names_every_bad_setting(monkeypatch: pytest.MonkeyPatch) -> None:
    from resight.settings import describe_error

    monkeypatch.setenv("RESIGHT_BUS_CONNECT", "tcp/nowhere")
    monkeypatch.setenv("RESIGHT_BUS_CONNECT_TIMEOUT_S", "soon")
    with pytest.raises(ValidationError) as info:
        BusSettings()
    text = describe_error(info.value)
    assert "RESIGHT_BUS_CONNECT: unparsable Zenoh endpoint 'tcp/nowhere'" in text
    assert "RESIGHT_BUS_CONNECT_TIMEOUT_S: " in text


def test_without_prefix_undoes_with_prefix() -> None:
    key = keys.drone_state("0")
    assert keys.without_prefix("t_9", keys.with_prefix("t_9", key)) == key
    assert keys.without_prefix("", key) == key
    assert keys.without_prefix("t_9", "other/resight/x") == "other/resight/x"
