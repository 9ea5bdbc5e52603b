"""Tello SDK 2.0 command parsing: text in, a validated command or the firmware's error reply out.

Pure: no sockets, no state. Ranges and reply strings follow the real firmware (see
``shared/reference/tello.md``): moves 20–500 cm, rotations 1–360°, ``go`` ±500 cm at 10–100 cm/s
with x, y, z not all within ±20, ``speed`` 10–100, ``rc`` ±100 (never answered), ``emergency``
(never answered); wrong argument counts or non-integers get ``error``, values outside the range
``out of range``, unknown words ``unknown command: <word>``.
"""

from __future__ import annotations

from dataclasses import dataclass

MOVES = ("up", "down", "left", "right", "forward", "back")
ROTATIONS = ("cw", "ccw")
READS = (
    "speed?",
    "battery?",
    "time?",
    "wifi?",
    "sdk?",
    "sn?",
    "height?",
    "temp?",
    "attitude?",
    "baro?",
    "acceleration?",
    "tof?",
    "active?",
    "hardware?",
)
SIMPLE_OK = (
    "command",
    "takeoff",
    "land",
    "streamon",
    "streamoff",
    "motoron",
    "motoroff",
    "throwfly",
    "stop",
    "keepalive",
    "mon",
    "moff",
)
NO_REPLY = ("emergency", "rc", "reboot")
SETTINGS = {
    "setfps": ("low", "middle", "high", "5", "15", "30"),
    "setresolution": ("low", "high", "480p", "720p"),
    "setbitrate": ("0", "1", "2", "3", "4", "5"),
    "downvision": ("0", "1"),
    "mdirection": ("0", "1", "2"),
}


@dataclass(frozen=True)
class Command:
    name: str
    args: tuple[int, ...] = ()
    text_args: tuple[str, ...] = ()

    @property
    def answered(self) -> bool:
        return self.name not in NO_REPLY


class CommandError(ValueError):
    """A command the firmware refuses; ``reply`` is what the drone answers (None = silence)."""

    def __init__(self, reply: str | None, why: str) -> None:
        super().__init__(why)
        self.reply = reply


def _ints(words: list[str], n: int, what: str) -> tuple[int, ...]:
    if len(words) != n:
        raise CommandError("error", f"{what}: expected {n} argument(s), got {len(words)}")
    out = []
    for w in words:
        try:
            out.append(int(w))
        except ValueError:
            raise CommandError("error", f"{what}: {w!r} is not an integer") from None
    return tuple(out)


def _in(v: int, lo: int, hi: int, what: str) -> None:
    if not lo <= v <= hi:
        raise CommandError("out of range", f"{what}: {v} outside {lo}..{hi}")


def parse(text: str) -> Command:
    """A validated command; raises CommandError carrying the firmware's reply."""
    words = text.strip().split()
    if not words:
        raise CommandError("error", "empty command")
    name, rest = words[0], words[1:]
    low = name.lower()
    if low in READS or low in SIMPLE_OK:
        if rest:
            raise CommandError("error", f"{low}: takes no arguments")
        return Command(low)
    if low in MOVES:
        (x,) = _ints(rest, 1, low)
        _in(x, 20, 500, low)
        return Command(low, (x,))
    if low in ROTATIONS:
        (x,) = _ints(rest, 1, low)
        _in(x, 1, 360, low)
        return Command(low, (x,))
    if low == "speed":
        (x,) = _ints(rest, 1, low)
        _in(x, 10, 100, low)
        return Command(low, (x,))
    if low == "go":
        if len(rest) == 5:  # go x y z speed mid: mission pads are not simulated
            raise CommandError("error", "go ... mid: mission pads are not available")
        x, y, z, s = _ints(rest, 4, low)
        for v in (x, y, z):
            _in(v, -500, 500, low)
        _in(s, 10, 100, low)
        if all(-20 <= v <= 20 for v in (x, y, z)):
            raise CommandError("out of range", "go: x, y and z all within ±20 cm")
        return Command(low, (x, y, z, s))
    if low == "curve":
        if len(rest) == 8:
            raise CommandError("error", "curve ... mid: mission pads are not available")
        vals = _ints(rest, 7, low)
        for v in vals[:6]:
            _in(v, -500, 500, low)
        _in(vals[6], 10, 60, low)
        return Command(low, vals)
    if low == "flip":
        if len(rest) != 1 or rest[0] not in ("l", "r", "f", "b"):
            raise CommandError("error", "flip: expected l, r, f or b")
        return Command(low, text_args=(rest[0],))
    if low == "rc":
        try:
            vals = _ints(rest, 4, low)
        except CommandError as exc:
            raise CommandError(None, str(exc)) from None
        if any(not -100 <= v <= 100 for v in vals):
            raise CommandError(None, f"rc: {vals} outside ±100")
        return Command(low, vals)
    if low in ("emergency", "reboot"):
        return Command(low)
    if low in SETTINGS:
        if len(rest) != 1 or rest[0] not in SETTINGS[low]:
            raise CommandError("error", f"{low}: expected one of {', '.join(SETTINGS[low])}")
        return Command(low, text_args=(rest[0],))
    if low in ("wifi", "ap"):
        if len(rest) != 2:
            raise CommandError("error", f"{low}: expected ssid and password")
        return Command(low, text_args=tuple(rest))
    if low == "port":
        a, b = _ints(rest, 2, low)
        _in(a, 1025, 65535, low)
        _in(b, 1025, 65535, low)
        return Command(low, (a, b))
    raise CommandError(f"unknown command: {name}", f"unknown command {name!r}")
