"""What goes to the browser: JSON text items and binary frames (a 4-byte big-endian header length, the
JSON header, the payload), and protobuf messages as JSON."""

from __future__ import annotations

import json
import math
import struct
from typing import Any

from google.protobuf import json_format
from google.protobuf.message import Message

from resight_dashboard.hub import Item


def frame_bytes(header: dict[str, Any], payload: bytes) -> bytes:
    """Binary page frame: 4-byte big-endian header length, UTF-8 JSON header, payload."""
    head = json.dumps(header, separators=(",", ":"), allow_nan=False).encode()
    return struct.pack(">I", len(head)) + head + payload


def parse_frame(data: bytes) -> tuple[dict[str, Any], bytes]:
    """Inverse of :func:`frame_bytes` (used by tests and tools)."""
    if len(data) < 4:
        raise ValueError(f"frame of {len(data)} bytes has no header length")
    (n,) = struct.unpack(">I", data[:4])
    if 4 + n > len(data):
        raise ValueError(f"frame header length {n} exceeds the frame ({len(data)} bytes)")
    header = json.loads(data[4 : 4 + n])
    if not isinstance(header, dict):
        raise ValueError("frame header is not a JSON object")
    return header, data[4 + n :]


def finite(v: float, digits: int = 4) -> float | None:
    return round(v, digits) if math.isfinite(v) else None


def to_dict(msg: Message) -> dict[str, Any]:
    d = json_format.MessageToDict(
        msg,
        preserving_proto_field_name=True,
        always_print_fields_with_no_presence=True,
        unquote_int64_if_possible=True,
    )
    return d


def json_item(topic: str, data: dict[str, Any]) -> Item:
    return Item(topic, text=json.dumps({"topic": topic, "data": data}, separators=(",", ":"), allow_nan=False))
