"""The MCAP core without a bus: schemas, unknown encodings, malformed payloads, summaries."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest
from mcap.reader import make_reader
from resight import foxglove
from resight.bus import codec, keys
from resight.v1 import common_pb2, drone_pb2, rover_pb2
from resight_recorder.mcap_io import McapRecording, describe, protobuf_class, read_recording


def test_non_protobuf_and_unknown_schema_are_kept_without_a_schema(tmp_path: Path) -> None:
    path = tmp_path / "mixed.mcap"
    state = drone_pb2.DroneState(drone_id="0", yaw_rad=1.25)
    with McapRecording(path, compression="none") as rec:
        rec.write("resight/a", b'{"x": 1}', "application/json", 5_000_000)
        rec.write("resight/b", b"\x08\x01", "application/protobuf;acme.v9.Thing", 6_000_000)
        rec.write(keys.drone_state("0"), state.SerializeToString(), codec.encoding_text(state), 7_000_000)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    by_topic = {c.topic: c for c in summary.channels.values()}
    assert by_topic["resight/a"].schema_id == 0 and by_topic["resight/a"].message_encoding == "application/json"
    assert by_topic["resight/b"].schema_id == 0
    assert summary.schemas[by_topic[keys.drone_state("0")].schema_id].name == "resight.v1.DroneState"
    back = list(read_recording(path))
    assert [(r.topic, r.encoding, r.log_time_ns) for r in back] == [
        ("resight/a", "application/json", 5_000_000),
        ("resight/b", "application/protobuf;acme.v9.Thing", 6_000_000),
        (keys.drone_state("0"), "application/protobuf;resight.v1.DroneState", 7_000_000),
    ]
    assert drone_pb2.DroneState.FromString(back[2].data).yaw_rad == 1.25
    assert describe(path) == {
        "messages": 3,
        "derived_messages": 0,
        "duration_s": 0.002,
        "topics": {"resight/a": 1, "resight/b": 1, keys.drone_state("0"): 1},
    }


def test_malformed_frame_is_stored_but_gets_no_companion(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "bad.mcap"
    enc = codec.encoding_text(rover_pb2.RgbdFrame)
    with caplog.at_level(logging.WARNING), McapRecording(path) as rec:
        for t in range(3):
            rec.write(keys.rover_rgbd("0"), b"\x2a\xff\xff\xff\xff\x0f", enc, 100 + t)
    assert rec.summary()["messages"] == 3 and rec.derived == 0
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and keys.rover_rgbd("0") in warnings[0]
    assert [r.data for r in read_recording(path)] == [b"\x2a\xff\xff\xff\xff\x0f"] * 3


def test_companions_of_compressed_drone_video() -> None:
    frame = drone_pb2.DroneVideoFrame(
        header=common_pb2.Header(stamp_ns=3_500_000_001, frame_id="drone/0/camera"),
        image=common_pb2.Image(encoding="jpeg", data=b"\xff\xd8\xff\xe0fake"),
    )
    ((suffix, msg),) = foxglove.companions("resight.v1.DroneVideoFrame", frame.SerializeToString())
    assert suffix == "image" and msg.DESCRIPTOR.full_name == "foxglove.CompressedImage"
    assert msg.format == "jpeg" and msg.data == b"\xff\xd8\xff\xe0fake"  # type: ignore[attr-defined]
    assert (msg.timestamp.seconds, msg.timestamp.nanos) == (3, 500_000_001)  # type: ignore[attr-defined]
    assert foxglove.companions("resight.v1.DroneState", b"") == []


def test_companion_of_h264_drone_video_is_foxglove_compressed_video() -> None:
    unit = b"\x00\x00\x00\x01\x67sps\x00\x00\x00\x01\x68pps\x00\x00\x01\x65idr"
    frame = drone_pb2.DroneVideoFrame(
        header=common_pb2.Header(stamp_ns=7_000_000_002, frame_id="drone/0/camera"),
        image=common_pb2.Image(width=960, height=720, encoding="h264", data=unit),
        keyframe=True,
    )
    ((suffix, msg),) = foxglove.companions("resight.v1.DroneVideoFrame", frame.SerializeToString())
    assert suffix == "image" and msg.DESCRIPTOR.full_name == "foxglove.CompressedVideo"
    assert msg.format == "h264" and msg.data == unit  # type: ignore[attr-defined]
    assert (msg.timestamp.seconds, msg.timestamp.nanos) == (7, 2)  # type: ignore[attr-defined]


def test_protobuf_class_lookup() -> None:
    assert protobuf_class("resight.v1.RgbdFrame") is rover_pb2.RgbdFrame
    cls = protobuf_class("foxglove.RawImage")
    assert cls is not None and cls.DESCRIPTOR.full_name == "foxglove.RawImage"
    assert protobuf_class("foxglove.NoSuchThing") is None
    assert protobuf_class("acme.v9.Thing") is None
