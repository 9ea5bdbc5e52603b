"""record → MCAP (schemas, Foxglove companions) → replay: the same bytes, in the same order."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import zenoh
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from google.protobuf.message import Message
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from resight.bus import codec, keys
from resight.bus.node import Node
from resight.testing.bus import Router, wait_until
from resight.v1 import common_pb2, drone_pb2, health_pb2, rover_pb2, sim_pb2, tracker_pb2
from resight_recorder.mcap_io import META_DERIVED, META_ENCODING, read_recording
from resight_recorder.recorder import Recorder
from resight_recorder.replay import Replayer

RESIGHT = str(Path(sys.executable).parent / "resight")


def _pose(x: float, y: float, z: float) -> common_pb2.Pose:
    return common_pb2.Pose(position_m=common_pb2.Vec3(x=x, y=y, z=z), orientation=common_pb2.Quaternion(z=0.6, w=0.8))


def _traffic(seed: int = 7) -> list[tuple[str, bytes, str]]:
    """(key, payload, encoding) of a small mixed stream, in publishing order."""
    rng = np.random.default_rng(seed)
    out: list[tuple[str, bytes, str]] = []

    def add(key: str, msg: Message) -> None:
        out.append((key, msg.SerializeToString(), codec.encoding_text(msg)))

    for i in range(4):
        h = common_pb2.Header(stamp_ns=1_700_000_000_000_000_000 + i * 33_000_000, frame_id="rover/0/camera")
        color = rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)
        depth = rng.integers(0, 5000, (24, 32), dtype=np.uint16)
        add(
            keys.rover_rgbd("0"),
            rover_pb2.RgbdFrame(
                header=h,
                rover_id="0",
                seq=i,
                depth_scale=1000.0,
                color=common_pb2.Image(width=32, height=24, encoding="rgb8", step=96, data=color.tobytes()),
                depth=common_pb2.Image(width=32, height=24, encoding="16UC1", step=64, data=depth.tobytes()),
            ),
        )
        add(keys.drone_state("0"), drone_pb2.DroneState(header=h, drone_id="0", height_m=0.1 * i))
        add(keys.rover_pose("0"), rover_pb2.RoverPose(header=h, rover_id="0", T_world_base=_pose(i, 2.0, 0.0)))
        add(
            keys.drone_pose("0"),
            tracker_pb2.TrackedPose(header=h, drone_id="0", T_world_body=_pose(0.5, i, 1)),
        )
        add(
            keys.sim_truth("drone", "0"),
            sim_pb2.TruthPose(header=h, vehicle_id="0", T_world_body=_pose(0.25 * i, 0, 1.5)),
        )
    # a payload that is not protobuf is recorded (and replayed) too, with its encoding
    out.append((keys.MISSION_STATUS, json.dumps({"state": "idle"}).encode(), "application/json"))
    return out


def _publish(node: Node, traffic: list[tuple[str, bytes, str]], gap_s: float = 0.003) -> None:
    for key, data, enc in traffic:
        node.session.put(
            node.key(key),
            data,
            encoding=zenoh.Encoding(enc),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        time.sleep(gap_s)


def _wait_matched(node: Node, key: str) -> None:
    pub = node.session.declare_publisher(node.key(key))
    try:
        assert wait_until(lambda: pub.matching_status.matching, 10.0), f"nobody subscribed to {key}"
    finally:
        pub.undeclare()


def test_record_then_replay_same_bytes_same_order(make_node: Callable[..., Node], tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    pub_node, rec_node, sub_node = make_node(), make_node(), make_node()
    recorder = Recorder(rec_node, out)
    recorder.start()
    _wait_matched(pub_node, keys.rover_rgbd("0"))
    traffic = _traffic()
    heartbeat = health_pb2.ServiceHealth(service="x", instance="0", pid=1)
    pub_node.session.put(
        pub_node.key(keys.health("x", "0")),
        heartbeat.SerializeToString(),
        encoding=codec.encoding_for(heartbeat),
    )
    _publish(pub_node, traffic)
    assert wait_until(lambda: recorder.recording.messages + recorder.skipped >= len(traffic) + 1, 10.0)
    summary = recorder.stop()
    assert summary["messages"] == len(traffic) and summary["dropped"] == 0
    assert recorder.skipped == 1  # the heartbeat (no --with-health)
    assert summary["topics"][keys.rover_rgbd("0")] == 4
    assert summary["derived_messages"] == 4 * 2 + 4 * 3  # color+depth per frame, 3 poses per step

    # the recording holds the original payloads, unprefixed keys and encodings, in order
    recorded = [(r.topic, r.data, r.encoding) for r in read_recording(out)]
    assert recorded == traffic

    # replay through the bus: a subscriber sees exactly the recorded messages in order
    got: list[tuple[str, bytes, str]] = []
    prefix = sub_node.settings.key_prefix
    sub_node.subscribe_raw(
        keys.ALL,
        lambda s: got.append((keys.without_prefix(prefix, str(s.key_expr)), s.payload.to_bytes(), str(s.encoding))),
    )
    time.sleep(0.2)
    replay_node = make_node()
    result = Replayer(replay_node, out, rate=0).run()
    assert result["messages"] == len(traffic)
    assert wait_until(lambda: len(got) >= len(traffic), 10.0)
    time.sleep(0.1)
    assert got == traffic


def test_mcap_schemas_and_foxglove_companions(make_node: Callable[..., Node], tmp_path: Path) -> None:
    out = tmp_path / "fox.mcap"
    pub_node, rec_node = make_node(), make_node()
    recorder = Recorder(rec_node, out, [keys.rover_rgbd("0"), keys.rover_pose("0")], compression="zstd")
    recorder.start()
    _wait_matched(pub_node, keys.rover_rgbd("0"))
    _wait_matched(pub_node, keys.rover_pose("0"))
    traffic = [t for t in _traffic(3) if t[0] in (keys.rover_rgbd("0"), keys.rover_pose("0"))]
    _publish(pub_node, traffic)
    assert wait_until(lambda: recorder.recording.messages >= len(traffic), 10.0)
    recorder.stop()

    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        schemas = {s.name: s.encoding for s in summary.schemas.values()}
        assert schemas == {
            "resight.v1.RgbdFrame": "protobuf",
            "resight.v1.RoverPose": "protobuf",
            "foxglove.RawImage": "protobuf",
            "foxglove.PoseInFrame": "protobuf",
        }
        chans = {c.topic: c for c in summary.channels.values()}
        color_topic = f"{keys.rover_rgbd('0')}/foxglove/color"
        assert chans[color_topic].metadata[META_DERIVED] == "true"
        assert META_DERIVED not in chans[keys.rover_rgbd("0")].metadata
        assert chans[keys.rover_rgbd("0")].metadata[META_ENCODING] == "application/protobuf;resight.v1.RgbdFrame"
        decoded = list(reader.iter_decoded_messages())
    frames = [d for _, c, _, d in decoded if c.topic == keys.rover_rgbd("0")]
    colors = [d for _, c, _, d in decoded if c.topic == color_topic]
    depths = [d for _, c, _, d in decoded if c.topic.endswith("/foxglove/depth")]
    poses = [d for _, c, _, d in decoded if c.topic == f"{keys.rover_pose('0')}/foxglove/pose"]
    assert len(frames) == len(colors) == len(depths) == len(poses) == 4
    for frame, color, depth in zip(frames, colors, depths, strict=True):
        assert color.DESCRIPTOR.full_name == RawImage.DESCRIPTOR.full_name
        assert (color.width, color.height, color.encoding, color.step) == (32, 24, "rgb8", 96)
        assert color.data == frame.color.data
        assert depth.encoding == "16UC1" and depth.data == frame.depth.data
        assert color.frame_id == "rover/0/camera"
        assert color.timestamp.seconds * 10**9 + color.timestamp.nanos == frame.header.stamp_ns
    assert poses[2].DESCRIPTOR.full_name == PoseInFrame.DESCRIPTOR.full_name
    assert (poses[2].pose.position.x, poses[2].pose.position.y) == (2.0, 2.0)
    assert poses[2].pose.orientation.w == pytest.approx(0.8)


def test_replay_keeps_timing_divided_by_rate(make_node: Callable[..., Node], tmp_path: Path) -> None:
    """Two messages 0.4 s apart at --rate 2 are replayed no less than 0.2 s apart."""
    from resight_recorder.mcap_io import McapRecording

    path = tmp_path / "gap.mcap"
    msg = drone_pb2.DroneState(drone_id="0")
    with McapRecording(path) as rec:
        rec.write(keys.drone_state("0"), msg.SerializeToString(), codec.encoding_text(msg), 1_000_000_000)
        rec.write(keys.drone_state("0"), msg.SerializeToString(), codec.encoding_text(msg), 1_400_000_000)
    sub_node = make_node()
    times: list[float] = []
    sub_node.subscribe_raw(keys.drone_state("0"), lambda s: times.append(time.monotonic()))
    time.sleep(0.2)
    result = Replayer(make_node(), path, rate=2.0).run()
    assert wait_until(lambda: len(times) == 2, 5.0)
    assert result["duration_s"] == pytest.approx(0.4)
    assert times[1] - times[0] >= 0.19


@pytest.mark.slow
def test_ctrl_c_during_recording_leaves_a_readable_file(
    router: Router, key_prefix: str, make_node: Callable[..., Node], tmp_path: Path
) -> None:
    out = tmp_path / "sigint.mcap"
    env = dict(os.environ, RESIGHT_BUS_KEY_PREFIX=key_prefix)
    proc = subprocess.Popen(
        [RESIGHT, "record", "-o", str(out), "--connect", router.endpoint, "--json"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        node = make_node()
        _wait_matched(node, keys.drone_state("0"))
        for i in range(25):
            m = drone_pb2.DroneState(header=common_pb2.Header(stamp_ns=i), drone_id="0", height_m=i / 10)
            node.session.put(node.key(keys.drone_state("0")), m.SerializeToString(), encoding=codec.encoding_for(m))
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    summary = json.loads(stdout)
    assert summary["messages"] == 25
    with open(out, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None  # finished: summary section and footer written
        stamps = []
        for _, channel, message in reader.iter_messages():
            state = drone_pb2.DroneState.FromString(message.data)
            stamps.append(state.header.stamp_ns)
            assert channel.topic == keys.drone_state("0")
    assert stamps == list(range(25))


def test_cli_replay_json_and_bad_file(
    router: Router,
    key_prefix: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from resight.cli import main as resight_main
    from resight_recorder.mcap_io import McapRecording

    monkeypatch.setenv("RESIGHT_BUS_KEY_PREFIX", key_prefix)
    path = tmp_path / "one.mcap"
    m = drone_pb2.DroneState(drone_id="0")
    with McapRecording(path) as rec:
        for i in range(3):
            rec.write(keys.drone_state("0"), m.SerializeToString(), codec.encoding_text(m), 10**9 + i * 10**7)
    # the CLI installs SIGINT/SIGTERM handlers; give pytest its own back afterwards
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        code = resight_main(
            ["replay", str(path), "--connect", router.endpoint, "--json", "--rate", "0", "--start-delay", "0"]
        )
        doc = json.loads(capsys.readouterr().out)
        assert code == 0 and doc["messages"] == 3 and doc["topics"] == {keys.drone_state("0"): 3}
        assert doc["duration_s"] == pytest.approx(0.02)
        code = resight_main(["replay", str(tmp_path / "missing.mcap"), "--connect", router.endpoint])
        assert code == 2 and "no such recording" in capsys.readouterr().err
        code = resight_main(["replay", str(path), "--rate", "-1", "--connect", router.endpoint])
        assert code == 2 and "--rate" in capsys.readouterr().err
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)
