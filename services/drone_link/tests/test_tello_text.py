"""The driver-edge parsers against the real firmware formats (tello.md) and bad input."""

from __future__ import annotations

import math

import pytest
from resight_drone_link import tello_text as tt

REAL = (
    b"mid:-1;x:-100;y:-100;z:-100;mpry:-1,-1,-1;pitch:3;roll:-2;yaw:90;vgx:5;vgy:-3;vgz:0;"
    b"templ:66;temph:68;tof:6553;h:120;bat:87;baro:118.26;time:12;agx:7.00;agy:0.00;agz:-997.00;\r\n"
)


def test_state_string_to_si() -> None:
    s = tt.parse_state(REAL)
    assert s.pitch_rad == pytest.approx(math.radians(3))
    assert s.roll_rad == pytest.approx(math.radians(-2))
    # Tello yaw is clockwise positive; ours counter-clockwise
    assert s.yaw_rad == pytest.approx(-math.pi / 2)
    assert s.velocity_mps == pytest.approx((0.5, -0.3, 0.0))
    assert s.acceleration_mps2[2] == pytest.approx(-0.997 * 9.80665)
    assert s.acceleration_mps2[0] == pytest.approx(0.007 * 9.80665)
    assert math.isnan(s.tof_m)  # 6553 = out of range
    assert s.height_m == pytest.approx(1.2)
    assert s.battery_pct == 87
    assert s.baro_m == pytest.approx(118.26)
    assert s.flight_time_s == 12
    assert s.temperature_c == pytest.approx(67.0)
    assert s.extra["mpry"] == "-1,-1,-1"


def test_tof_in_range_is_metres() -> None:
    s = tt.parse_state(REAL.replace(b"tof:6553", b"tof:81"))
    assert s.tof_m == pytest.approx(0.81)


@pytest.mark.parametrize(
    ("data", "fragment"),
    [
        (b"\xff\xfe\x00garbage", "not ASCII"),
        (REAL.replace(b"pitch:3;", b""), "pitch"),
        (REAL.replace(b"bat:87", b"bat:x7"), "'bat' is not a number"),
        (REAL.replace(b"bat:87", b"bat:187"), "outside 0..100"),
        (b"pitch:1;roll", "key:value"),
        (REAL.replace(b"agz:-997.00", b"agz:nan"), "not finite"),
    ],
)
def test_bad_state_names_the_problem(data: bytes, fragment: str) -> None:
    with pytest.raises(tt.TelloParseError, match=fragment):
        tt.parse_state(data)


def test_djitellopy_dict_with_numbers() -> None:
    fields = tt.split_state(REAL.decode())
    as_numbers: dict[str, object] = {k: (float(v) if k in ("agx", "baro") else v) for k, v in fields.items()}
    s = tt.state_from_fields(as_numbers)
    assert s.baro_m == pytest.approx(118.26)


def test_real_reply_formats() -> None:
    assert tt.parse_speed_mps("100.0") == pytest.approx(1.0)
    assert tt.parse_length_m("8dm", "height?") == pytest.approx(0.8)
    assert tt.parse_length_m("801mm", "tof?") == pytest.approx(0.801)
    assert tt.parse_length_m("80", "height?") == pytest.approx(0.8)
    assert tt.parse_temperature_c("58~62C") == pytest.approx(60.0)
    assert tt.parse_temperature_c("60C") == pytest.approx(60.0)
    assert tt.parse_time_s("0s") == 0.0
    assert tt.parse_battery_pct("87") == 87.0
    assert tt.parse_baro_m("118.26") == pytest.approx(118.26)
    with pytest.raises(tt.TelloParseError, match="battery"):
        tt.parse_battery_pct("ok")
    with pytest.raises(tt.TelloParseError, match="unit"):
        tt.parse_length_m("8km", "height?")


def test_reply_classification() -> None:
    assert tt.decode_reply(b"ok\r\n") == "ok"
    assert tt.is_ok("OK")
    assert tt.is_error("error Motor stop") and tt.is_error("out of range")
    assert not tt.is_ok("87") and not tt.is_error("87")
    with pytest.raises(tt.TelloParseError):
        tt.decode_reply(b"\xff\xfe\xfd")
    with pytest.raises(tt.TelloParseError):
        tt.decode_reply(b"\r\n")
