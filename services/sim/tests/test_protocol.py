"""Tello SDK command handling: the firmware's ranges, replies and error strings."""

from __future__ import annotations

import re

import pytest
from resight_sim.lockstep import SimConfig, Simulation
from resight_sim.tello.protocol import CommandError, parse
from resight_sim.world import World


@pytest.mark.parametrize(
    ("text", "reply"),
    [
        ("forward 19", "out of range"),
        ("forward 501", "out of range"),
        ("forward abc", "error"),
        ("forward", "error"),
        ("forward 50 60", "error"),
        ("cw 0", "out of range"),
        ("ccw 361", "out of range"),
        ("go 10 -20 15 50", "out of range"),
        ("go 100 0 0 5", "out of range"),
        ("go 600 0 0 50", "out of range"),
        ("speed 101", "out of range"),
        ("flip x", "error"),
        ("jump 3", "unknown command: jump"),
        ("", "error"),
        ("rc 0 0 0", None),
        ("rc 0 0 0 101", None),
    ],
)
def test_bad_commands_get_firmware_replies(text: str, reply: str | None) -> None:
    with pytest.raises(CommandError) as info:
        parse(text)
    assert info.value.reply == reply


def test_good_commands_parse() -> None:
    assert parse("forward 20").args == (20,)
    assert parse("go 0 0 21 100").args == (0, 0, 21, 100)
    assert parse("cw 360").args == (360,)
    assert not parse("emergency").answered and not parse("rc 1 2 3 4").answered


def test_drone_replies(world: World) -> None:
    sim = Simulation(SimConfig(seed=5), world=world)
    assert sim.drone_send("0", "command") == "ok"
    assert sim.drone_send("0", "forward 50") == "error Motor stop"
    assert sim.drone_send("0", "land") == "error Motor stop"
    assert sim.drone_send("0", "speed?") == "100.0"
    assert sim.drone_send("0", "speed 40") == "ok"
    assert sim.drone_send("0", "speed?") == "40.0"
    assert sim.drone_send("0", "time?") == "0s"
    assert re.fullmatch(r"\d+", sim.drone_send("0", "battery?") or "")
    assert re.fullmatch(r"\d+~\d+C", sim.drone_send("0", "temp?") or "")
    assert sim.drone_send("0", "height?") == "0dm"
    assert sim.drone_send("0", "rc 0 0 0 0") is None
    # a motion gets no immediate answer; its ok comes when the manoeuvre has ended
    assert sim.drone_send("0", "takeoff") is None
    assert sim.drone_reply("0") is None
    sim.step(1.0)
    assert sim.drone_reply("0") is None and sim.drone("0").flying
    for _ in range(120):
        sim.step(0.05)
        r = sim.drone_reply("0")
        if r is not None:
            break
    assert r == "ok" and 3.0 <= sim.t_s <= 9.0  # take-off takes 3-9 s
    assert sim.drone_reply("0") is None  # cleared
    assert sim.drone_send("0", "takeoff") == "error"
    h = int((sim.drone_send("0", "height?") or "x").removesuffix("dm"))
    assert 6 <= h <= 10
    tof = int((sim.drone_send("0", "tof?") or "x").removesuffix("mm"))
    z_belly = sim.drone("0").pos[2] - 0.0205
    assert abs(tof / 1000 - (z_belly - 0.24)) < 0.05  # still above the deck
    assert sim.drone_send("0", "forward 100") is None
    assert sim.drone_send("0", "cw 90") == "error"  # busy with the move
    assert sim.drone_run("0", "stop") == "ok"
    assert sim.drone_run("0", "emergency") == ""
    assert not sim.drone("0").flying


def test_state_string_format(world: World) -> None:
    sim = Simulation(SimConfig(seed=6), world=world)
    text = sim.drone_state_string("0")
    assert text.endswith(";\r\n") and text.isascii()
    fields = dict(f.split(":", 1) for f in text.strip().rstrip(";").split(";"))
    expected = [
        "mid",
        "x",
        "y",
        "z",
        "mpry",
        "pitch",
        "roll",
        "yaw",
        "vgx",
        "vgy",
        "vgz",
        "templ",
        "temph",
        "tof",
        "h",
        "bat",
        "baro",
        "time",
        "agx",
        "agy",
        "agz",
    ]
    assert list(fields) == expected
    assert fields["mid"] == "-2" and fields["h"] == "0" and fields["tof"] == "10"  # seated: ToF floor 10 cm
    assert -1100 < float(fields["agz"]) < -900
    for k in ("pitch", "roll", "yaw", "vgx", "tof", "h", "bat", "time"):
        int(fields[k])
