"""The Tello SDK 2.0 text protocol at the driver edge: state strings and replies → SI units.

Pure functions, no I/O. Everything the drone says is parsed here, defensively: real firmware answers
``speed?`` with ``"100.0"``, ``height?`` with ``"8dm"``, ``tof?`` with ``"801mm"``, ``temp?`` with
``"58~62C"``; a state datagram may be truncated, non-ASCII or carry floats where integers belong.
A parse failure raises :class:`TelloParseError` naming the field; the caller counts and skips it.

Units on the wire → SI here (and nowhere else in the system):
- pitch/roll/yaw: integer degrees → rad; the Tello's yaw is clockwise positive (seen from above),
  ours is counter-clockwise positive (z up), so ``yaw_rad = -radians(yaw_deg)``.
- vgx/vgy/vgz: dm/s → m/s (×0.1).  tof/h: cm → m; ``tof`` 6553 means "out of range" → NaN.
- agx/agy/agz: 0.001 g → m/s² (× 9.80665e-3).  baro: m.  time: s.  templ/temph: °C.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

G_MPS2 = 9.80665
TOF_OUT_OF_RANGE_CM = 6553

# Fields every state datagram must carry to be usable.
REQUIRED_FIELDS = ("pitch", "roll", "yaw", "vgx", "vgy", "vgz", "tof", "h", "bat", "agx", "agy", "agz")


class TelloParseError(ValueError):
    """A datagram or reply that does not have the expected format."""


@dataclass(frozen=True)
class StateSample:
    """One state datagram in SI units (see the module docstring for the conversions)."""

    pitch_rad: float
    roll_rad: float
    yaw_rad: float
    velocity_mps: tuple[float, float, float]
    acceleration_mps2: tuple[float, float, float]
    tof_m: float
    height_m: float
    battery_pct: float
    baro_m: float
    flight_time_s: float
    temperature_c: float
    extra: dict[str, str] = field(default_factory=dict)


def _number(fields: dict[str, str], key: str) -> float:
    if key not in fields:
        raise TelloParseError(f"state field {key!r} missing")
    text = fields[key].strip()
    try:
        value = float(text)
    except ValueError:
        raise TelloParseError(f"state field {key!r} is not a number: {text[:20]!r}") from None
    if not math.isfinite(value):
        raise TelloParseError(f"state field {key!r} is not finite: {text[:20]!r}")
    return value


def _accel(fields: dict[str, str], key: str) -> float:
    return _number(fields, key) * 1e-3 * G_MPS2


def split_state(text: str) -> dict[str, str]:
    """``"a:1;b:2;\\r\\n"`` → ``{"a": "1", "b": "2"}`` (``mpry:-1,-1,-1`` stays a string)."""
    out: dict[str, str] = {}
    for part in text.strip().split(";"):
        if not part:
            continue
        key, sep, value = part.partition(":")
        if not sep or not key:
            raise TelloParseError(f"state item without 'key:value': {part[:30]!r}")
        out[key.strip()] = value
    return out


def state_from_fields(fields: dict[str, object]) -> StateSample:
    """A :class:`StateSample` of already split fields (strings or numbers, e.g. djitellopy's dict)."""
    f = {k: str(v) for k, v in fields.items()}
    missing = [k for k in REQUIRED_FIELDS if k not in f]
    if missing:
        raise TelloParseError(f"state datagram lacks {', '.join(missing)}")
    tof_cm = _number(f, "tof")
    templ = _number(f, "templ") if "templ" in f else math.nan
    temph = _number(f, "temph") if "temph" in f else math.nan
    bat = _number(f, "bat")
    if not 0.0 <= bat <= 100.0:
        raise TelloParseError(f"state field 'bat' outside 0..100: {bat:g}")
    known = set(REQUIRED_FIELDS) | {"templ", "temph", "baro", "time"}
    return StateSample(
        pitch_rad=math.radians(_number(f, "pitch")),
        roll_rad=math.radians(_number(f, "roll")),
        yaw_rad=-math.radians(_number(f, "yaw")),
        velocity_mps=(0.1 * _number(f, "vgx"), 0.1 * _number(f, "vgy"), 0.1 * _number(f, "vgz")),
        acceleration_mps2=(_accel(f, "agx"), _accel(f, "agy"), _accel(f, "agz")),
        tof_m=math.nan if tof_cm >= TOF_OUT_OF_RANGE_CM else 0.01 * tof_cm,
        height_m=0.01 * _number(f, "h"),
        battery_pct=bat,
        baro_m=_number(f, "baro") if "baro" in f else math.nan,
        flight_time_s=_number(f, "time") if "time" in f else math.nan,
        temperature_c=0.5 * (templ + temph),
        extra={k: v for k, v in f.items() if k not in known},
    )


def parse_state(data: bytes) -> StateSample:
    """Parse one raw state datagram; raises :class:`TelloParseError` (non-ASCII, truncated, ...)."""
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError:
        raise TelloParseError(f"state datagram is not ASCII ({len(data)} bytes)") from None
    return state_from_fields(dict(split_state(text)))


# --- replies -----------------------------------------------------------------------------
def decode_reply(data: bytes) -> str:
    """Reply bytes → stripped text; raises :class:`TelloParseError` on non-UTF-8 garbage."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise TelloParseError(f"reply is not UTF-8 ({len(data)} bytes)") from None
    text = text.strip("\r\n\x00 ")
    if not text or any(ord(c) < 32 for c in text):
        raise TelloParseError(f"reply has no printable text: {text[:30]!r}")
    return text


def is_ok(reply: str) -> bool:
    return reply.strip().lower() == "ok"


def is_error(reply: str) -> bool:
    low = reply.strip().lower()
    return low.startswith("error") or low == "out of range" or low.startswith("unknown command")


_NUM_UNIT = re.compile(r"^\s*(-?\d+(?:\.\d+)?)\s*([a-zA-Z]*)\s*$")
_UNIT_TO_M = {"": 0.01, "cm": 0.01, "dm": 0.1, "mm": 0.001, "m": 1.0}


def _num_unit(reply: str, what: str) -> tuple[float, str]:
    m = _NUM_UNIT.match(reply)
    if not m:
        raise TelloParseError(f"{what} reply is not a number: {reply[:30]!r}")
    return float(m.group(1)), m.group(2).lower()


def parse_length_m(reply: str, what: str, default_unit: str = "cm") -> float:
    """``"8dm"`` → 0.8, ``"801mm"`` → 0.801, ``"80"`` → 0.8 (default cm)."""
    value, unit = _num_unit(reply, what)
    unit = unit or default_unit
    if unit not in _UNIT_TO_M:
        raise TelloParseError(f"{what} reply has an unknown unit {unit!r}: {reply[:30]!r}")
    return value * _UNIT_TO_M[unit]


def parse_speed_mps(reply: str) -> float:
    """``speed?`` answers cm/s as ``"100.0"`` (real firmware) or ``"100"``."""
    value, unit = _num_unit(reply, "speed?")
    if unit not in ("", "cm/s"):
        raise TelloParseError(f"speed? reply has an unknown unit: {reply[:30]!r}")
    return value * 0.01


def parse_battery_pct(reply: str) -> float:
    value, unit = _num_unit(reply, "battery?")
    if unit or not 0 <= value <= 100:
        raise TelloParseError(f"battery? reply is not a percentage: {reply[:30]!r}")
    return value


def parse_time_s(reply: str) -> float:
    value, unit = _num_unit(reply, "time?")
    if unit not in ("", "s"):
        raise TelloParseError(f"time? reply has an unknown unit: {reply[:30]!r}")
    return value


def parse_temperature_c(reply: str) -> float:
    """``"58~62C"`` → 60.0 (the mean of the range); ``"60C"`` → 60.0."""
    m = re.match(r"^\s*(-?\d+(?:\.\d+)?)\s*(?:~\s*(-?\d+(?:\.\d+)?))?\s*C?\s*$", reply)
    if not m:
        raise TelloParseError(f"temp? reply is not a temperature: {reply[:30]!r}")
    lo = float(m.group(1))
    hi = float(m.group(2)) if m.group(2) is not None else lo
    return 0.5 * (lo + hi)


def parse_baro_m(reply: str) -> float:
    value, unit = _num_unit(reply, "baro?")
    if unit not in ("", "m"):
        raise TelloParseError(f"baro? reply has an unknown unit: {reply[:30]!r}")
    return value
