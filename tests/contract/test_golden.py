"""Every message's wire format against committed golden bytes (tests/contract/golden/<Message>.bin).

After an INTENDED schema change (a field or message appended), regenerate and commit:
    .venv/bin/python -m resight.testing.golden --regen
"""

from __future__ import annotations

from pathlib import Path

import pytest
from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message import Message
from resight.bus import codec
from resight.testing.golden import canonical, canonical_bytes, golden_name

GOLDEN = Path(__file__).parent / "golden"
REGEN = "run `.venv/bin/python -m resight.testing.golden --regen` after an intended schema change"
CLASSES = codec.all_message_classes()


def _golden(name: str) -> bytes:
    path = GOLDEN / golden_name(name)
    if not path.is_file():
        pytest.fail(f"{name} has no golden file {path.name}; {REGEN}")
    return path.read_bytes()


def test_every_message_has_a_golden_file_and_no_file_is_orphaned() -> None:
    assert len(CLASSES) >= 30, sorted(CLASSES)  # the schemas of issue 2 at least
    missing = sorted(golden_name(n) for n in CLASSES if not (GOLDEN / golden_name(n)).is_file())
    assert missing == [], f"no golden file for {missing}; {REGEN}"
    orphans = sorted(p.name for p in GOLDEN.glob("*.bin") if p.name not in {golden_name(n) for n in CLASSES})
    assert orphans == [], f"golden files of messages that are gone (removing a message breaks the wire): {orphans}"


@pytest.mark.parametrize("name", sorted(CLASSES))
def test_golden_bytes_round_trip(name: str) -> None:
    cls = CLASSES[name]
    golden = _golden(name)
    # the canonical instance still serializes to the committed bytes: no field renumbered or retyped
    assert canonical_bytes(cls) == golden, f"{name}: wire format changed; {REGEN}"
    # decode through the codec (with the schema tag), re-encode: byte for byte the same
    msg = codec.decode(golden, codec.encoding_for(cls), cls)
    data, enc = codec.encode(msg)
    assert data == golden
    assert str(enc) == f"application/protobuf;{name}"
    assert msg == canonical(cls)


@pytest.mark.parametrize("name", sorted(CLASSES))
def test_golden_instance_sets_every_field(name: str) -> None:
    cls = CLASSES[name]
    msg = cls.FromString(_golden(name))
    set_fields = {f.name for f, _ in msg.ListFields()}
    expected = set()
    for f in cls.DESCRIPTOR.fields:
        oneof = f.containing_oneof
        if oneof is not None and len(oneof.fields) > 1 and oneof.fields[0].number != f.number:
            continue
        if f.type == FieldDescriptor.TYPE_MESSAGE and _depth_limited(cls, f):
            continue
        expected.add(f.name)
    assert expected - set_fields == set(), f"{name}: fields left unset in the golden instance"


def _depth_limited(cls: type[Message], f: FieldDescriptor) -> bool:
    return f.message_type is not None and f.message_type.full_name == cls.DESCRIPTOR.full_name


def test_schema_mismatch_is_rejected_naming_both() -> None:
    from resight.v1 import drone_pb2, rover_pb2

    data = _golden("resight.v1.RgbdFrame")
    with pytest.raises(codec.DecodeError, match="got resight.v1.RgbdFrame, expected resight.v1.DroneState"):
        codec.decode(data, codec.encoding_for(rover_pb2.RgbdFrame), drone_pb2.DroneState)
    with pytest.raises(codec.DecodeError, match="not tagged application/protobuf;resight.v1.RgbdFrame"):
        codec.decode(data, "zenoh/bytes", rover_pb2.RgbdFrame)
    with pytest.raises(codec.DecodeError, match="malformed resight.v1.RgbdFrame payload"):
        codec.decode(data[:-3], codec.encoding_for(rover_pb2.RgbdFrame), rover_pb2.RgbdFrame)


def test_decode_any_uses_the_tag() -> None:
    data = _golden("resight.v1.TrackedPose")
    msg = codec.decode_any(data, "application/protobuf;resight.v1.TrackedPose")
    assert type(msg).DESCRIPTOR.full_name == "resight.v1.TrackedPose"
    with pytest.raises(codec.DecodeError, match="unknown schema 'resight.v1.Nope'"):
        codec.decode_any(data, "application/protobuf;resight.v1.Nope")
