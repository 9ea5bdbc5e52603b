"""The tracker pipeline with asynchronous renders, and the tracker service on the bus: the hand-over,
renders through the renderer service, the local fallback, and bad input named and dropped."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import cv2
import numpy as np
import pytest
from resight import geometry, vehicles
from resight.bus import keys
from resight.bus.node import Node
from resight.render import PointMap
from resight.v1 import common_pb2, drone_pb2, rover_pb2, tracker_pb2
from resight_renderer.service import RendererService
from resight_renderer.settings import RendererSettings
from resight_tracker.pipeline import RenderAsk, TrackerConfig, TrackerPipeline, gray_frame
from resight_tracker.service import TrackerService
from resight_tracker.settings import TrackerSettings
from resight_tracker.synthetic import PlaneScene
from resight_tracker.vo import RenderedView

W, H = 480, 360
INTR = geometry.intrinsics(W, H, 340.0, 340.0, (W - 1) / 2, (H - 1) / 2)
K = geometry.K_of(INTR)
SCENE = PlaneScene(seed=3)
T_BC = vehicles.T_body_camera()


def body(x: float) -> np.ndarray:
    return geometry.body_pose(x, 0.1, 0.9, 0.05)


def frame(T_wb: np.ndarray, stamp_ns: int, seq: int) -> drone_pb2.DroneVideoFrame:
    rgb, _ = SCENE.render(T_wb @ T_BC, K, W, H)
    return drone_pb2.DroneVideoFrame(
        header=common_pb2.Header(stamp_ns=stamp_ns),
        drone_id="0",
        seq=seq,
        image=geometry.image_msg(rgb, "rgb8"),
        intrinsics=INTR,
    )


class H264Frames:
    """The frames of one flight as a Tello sends them: H.264 access units (libx264, a key frame
    every 15 units), encoded in order."""

    def __init__(self) -> None:
        from resight.testing.h264 import H264Stream

        self._enc = H264Stream(W, H, gop=15, fps=15, bit_rate=1_000_000)

    def __call__(self, T_wb: np.ndarray, stamp_ns: int, seq: int) -> drone_pb2.DroneVideoFrame:
        from resight import video

        rgb, _ = SCENE.render(T_wb @ T_BC, K, W, H)
        unit = self._enc.encode(rgb)
        return drone_pb2.DroneVideoFrame(
            header=common_pb2.Header(stamp_ns=stamp_ns),
            drone_id="0",
            seq=seq + 1,
            image=common_pb2.Image(width=W, height=H, encoding="h264", data=unit),
            intrinsics=INTR,
            keyframe=video.is_keyframe(unit),
        )


def scene_view(ask: RenderAsk) -> RenderedView:
    k = geometry.K_of(ask.intrinsics)
    rgb, depth = SCENE.render(ask.T_world_camera, k, ask.intrinsics.width, ask.intrinsics.height)
    return RenderedView(rgb, depth, ask.T_world_camera)


def handover_msg(T_wb: np.ndarray, hid: str = "h1", drone: str = "0") -> tracker_pb2.Handover:
    return tracker_pb2.Handover(
        header=common_pb2.Header(stamp_ns=1),
        drone_id=drone,
        handover_id=hid,
        T_world_body=geometry.T_to_pose(T_wb),
        covariance=list((np.eye(3) * 0.01**2).ravel()),
        yaw_var_rad2=0.0001,
    )


@pytest.mark.parametrize("encoding", ["rgb8", "h264"])
def test_asynchronous_anchors_answered_late_pull_a_biased_track_back_to_the_truth(encoding: str) -> None:
    """The drone flies 0.6 m forward while the locomotion model is told 0.8 m (Table I's overshoot,
    exaggerated); renders come back two frames after they were asked, rendered at the pose of the
    frame that asked. The anchors carry the estimate to the truth regardless — from raw frames and
    from the H.264 units a Tello sends (decoded to their luma)."""
    frame = globals()["frame"] if encoding == "rgb8" else H264Frames()
    p = TrackerPipeline(TrackerConfig(seed=1))
    p.on_video("0", frame(body(0.0), 0, 0))
    asks = p.on_handover(handover_msg(body(0.0))).renders
    assert [a.purpose for a in asks] == ["handover"]
    out = p.on_render(asks[0], scene_view(asks[0]))
    assert out.poses and out.poses[0].handover_id == "h1"
    cmd = drone_pb2.DroneCommand(
        header=common_pb2.Header(stamp_ns=0),
        request_id="m1",
        kind=drone_pb2.DroneCommand.KIND_MOVE,
        direction=drone_pb2.DroneCommand.DIRECTION_FORWARD,
        distance_m=0.8,
    )
    p.on_cmd_sent("0", cmd)
    waiting: list[tuple[int, RenderAsk]] = []
    anchored = 0
    est = None
    n = 45
    for i in range(1, n + 1):
        x = 0.6 * min(1.0, i / 30)
        for due, ask in [w for w in waiting if w[0] <= i]:
            p.on_render(ask, scene_view(ask))
            waiting.remove((due, ask))
        out = p.on_video("0", frame(body(x), int(i * 1e9 / 15), i))
        waiting += [(i + 2, a) for a in out.renders]
        est = out.poses[-1]
        anchored += est.vo_anchored
    assert est is not None
    assert anchored >= 5
    assert abs(est.position_m.x - 0.6) < 0.02, est.position_m
    assert est.handover_id == "h1" and not est.lost
    # the counters bench live reads: every frame seen, the ones after the hand-over tracked
    d = p.drones["0"]
    assert (d.frames_decoded, d.frames_seen, d.frames_tracked) == (n + 1, n + 1, n)
    if encoding == "h264":
        assert d.h264 is not None and (d.h264.decoded, d.h264.gaps, d.h264.errors) == (n + 1, 0, 0)


def test_h264_frames_wait_for_a_key_frame_after_a_lost_unit_and_name_a_wrong_size() -> None:
    enc = H264Frames()
    units = [enc(body(0.01 * i), int(i * 1e9 / 15), i) for i in range(20)]
    p = TrackerPipeline(TrackerConfig(seed=1))
    d = p.drones["0"]
    got = [d.decode(u) is not None for u in units[:3]]
    got += [d.decode(u) is not None for u in units[4:17]]  # unit seq 4 lost
    # seq 5..15 wait (no key frame), seq 16 is the key frame of the second group (index 15)
    assert got == [True] * 3 + [False] * 11 + [True] * 2
    assert d.h264 is not None and d.h264.gaps == 1 and d.frames_decoded == 5
    bad = drone_pb2.DroneVideoFrame()
    bad.CopyFrom(units[17])
    bad.image.width = 640
    with pytest.raises(ValueError, match="says 640x360 but decodes to 480x360"):
        d.decode(bad)


def test_bad_input_is_named_and_dropped() -> None:
    p = TrackerPipeline(TrackerConfig())
    with pytest.raises(ValueError, match="unknown drone '7'"):
        p.on_handover(handover_msg(body(0.0), drone="7"))
    ack = drone_pb2.DroneCommandAck(request_id="never", kind=drone_pb2.DroneCommand.KIND_MOVE, sent="forward 50")
    with pytest.raises(ValueError, match="ack for a command the tracker never saw"):
        p.on_ack("0", ack)
    stale = RenderAsk("0-anchor-99", "0", "anchor", np.eye(4), INTR)
    with pytest.raises(ValueError, match="render answer for a stale request"):
        p.on_render(stale, None)
    # a hover's ack (nothing flown) is no error
    p.on_ack("0", drone_pb2.DroneCommandAck(request_id="h", kind=drone_pb2.DroneCommand.KIND_HOVER))


def _wait(pred: Callable[[], bool], timeout_s: float = 20.0) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(0.05)
    return pred()


def scene_map() -> PointMap:
    pm = PointMap(voxel_m=0.01)
    for x in (-0.3, 0.0, 0.3):
        T = body(x) @ T_BC
        rgb, depth = SCENE.render(T, K, W, H)
        pm.integrate(rgb, depth, INTR, T)
    return pm


@pytest.mark.parametrize("renderer_up", [True, False])
def test_the_service_hands_over_through_the_renderer_or_renders_locally(
    make_node: Callable[..., Node], renderer_up: bool, caplog: pytest.LogCaptureFixture
) -> None:
    pm = scene_map()
    renderer = RendererService(make_node(), RendererSettings(), pmap=pm)
    if renderer_up:
        renderer.start()
    tracker = TrackerService(make_node(), TrackerSettings(render_deadline_s=0.5))
    tracker.map.set_map(pm)  # its copy of the map store's map (no map store in this test)
    tracker.start()
    client = make_node()
    poses: list[tracker_pb2.TrackedPose] = []
    got = threading.Event()

    def on_pose(m: tracker_pb2.TrackedPose, _k: str) -> None:
        poses.append(m)
        if m.handover_id == "h1":
            got.set()

    client.subscribe(keys.drone_pose("0"), tracker_pb2.TrackedPose, on_pose)
    video = client.publisher(keys.drone_video("0"), drone_pb2.DroneVideoFrame)
    handover = client.publisher(keys.drone_handover("0"), tracker_pb2.Handover, sensor=False)
    other = client.publisher(keys.drone_handover("7"), tracker_pb2.Handover, sensor=False)
    time.sleep(0.5)  # the subscriptions reach the router
    with caplog.at_level(logging.WARNING):
        other.put(handover_msg(body(0.0), drone="7"))
        for i in range(3):
            video.put(frame(body(0.0), time.time_ns(), i))
            time.sleep(0.1)
        handover.put(handover_msg(body(0.0)))
        i = 3
        while not got.is_set() and i < 100:
            video.put(frame(body(0.0), time.time_ns(), i))
            i += 1
            time.sleep(0.1)
        assert got.is_set(), "no TrackedPose of the hand-over"
        for _ in range(10):  # a few frames on the track: the anchors ask for renders too
            video.put(frame(body(0.0), time.time_ns(), i))
            i += 1
            time.sleep(0.1)
        assert _wait(lambda: tracker.remote_renders + tracker.local_renders >= 2)
    c = tracker.health_counters()
    if renderer_up:
        assert c["tracker.remote_renders"] >= 2 and c["tracker.local_renders"] == 0
    else:
        assert c["tracker.local_renders"] >= 2 and c["tracker.remote_renders"] == 0
        assert sum("rendering locally" in r.getMessage() for r in caplog.records) == 1  # logged once
    assert any("unknown drone '7'" in r.getMessage() and "handover" in r.getMessage() for r in caplog.records)
    p = [m for m in poses if m.handover_id == "h1"][-1]
    assert abs(p.position_m.x) < 0.02 and abs(p.position_m.y - 0.1) < 0.02
    tracker.close()
    renderer.close()


def test_a_map_copy_older_than_the_stores_last_reset_is_not_rendered(make_node: Callable[..., Node]) -> None:
    """After a map reset (another world: the simulator was reset), a renderer still holding the old
    copy must not give the tracker its views: the follower knows the reset's version."""
    from resight.render.follow import MapFollower
    from resight.v1 import map_pb2

    f = MapFollower(make_node())
    assert f.current(0)  # nothing announced yet
    f._on_stats(map_pb2.MapStats(points=5000, map_version=6), "k")
    assert f.current(3)  # an older copy of the same world is fine (it lacks a scene or two)
    f._on_stats(map_pb2.MapStats(points=0, map_version=7), "k")  # the store was reset
    f._on_stats(map_pb2.MapStats(points=4000, map_version=8), "k")
    assert not f.current(6) and f.current(7) and f.current(8)


def test_the_detector_learns_its_background_again_at_a_hand_over() -> None:
    """The drone sits on the deck at a hand-over: the rover frame after it is the background, whatever
    the room looked like before (a new session, another world after a simulator reset)."""
    p = TrackerPipeline(TrackerConfig())
    rk = geometry.intrinsics(160, 120, 120.0, 120.0, 79.5, 59.5)

    def rgbd(seed: int, stamp: int) -> rover_pb2.RgbdFrame:
        rng = np.random.default_rng(seed)
        rgb = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
        depth = np.full((120, 160), 2000, np.uint16)
        return rover_pb2.RgbdFrame(
            header=common_pb2.Header(stamp_ns=stamp),
            rover_id="0",
            intrinsics=rk,
            color=geometry.image_msg(rgb, "rgb8"),
            depth=geometry.image_msg(depth, "16UC1"),
            depth_scale=1000.0,
            odom_T_world_camera=geometry.T_to_pose(np.eye(4)),
        )

    p.on_rgbd(rgbd(1, 1))
    assert p.detector is not None and p.detector.bg is not None
    bg_a = p.detector.bg.copy()
    p.on_video("0", frame(body(0.0), 2, 0))
    p.on_handover(handover_msg(body(0.0)))
    out = p.on_rgbd(rgbd(2, 3))  # another room
    assert out.detections[0].detected is False
    b = np.asarray(geometry.image_array(rgbd(2, 3).color), np.uint8)
    assert not np.allclose(p.detector.bg, bg_a)
    np.testing.assert_allclose(p.detector.bg, b.astype(np.float32) @ np.array([0.299, 0.587, 0.114]), atol=1.0)


def test_video_frames_are_decoded_once_to_the_grey_the_vo_uses() -> None:
    """A JPEG goes straight to its luma: the same grey (within JPEG's rounding) as decoding to colour
    and converting, which is what the VO did before; rgb8 and mono8 frames too; bad frames named."""
    rng = np.random.default_rng(4)
    rgb = cv2.GaussianBlur(rng.integers(0, 255, (72, 96, 3), dtype=np.uint8), (5, 5), 1.5)
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
    assert ok
    jpeg = common_pb2.Image(width=96, height=72, encoding="jpeg", data=buf.tobytes())
    via_colour = cv2.cvtColor(np.asarray(geometry.image_array(jpeg), np.uint8), cv2.COLOR_RGB2GRAY)
    g = gray_frame(jpeg)
    assert g.shape == (72, 96) and g.dtype == np.uint8
    assert np.abs(g.astype(int) - via_colour.astype(int)).max() <= 2
    assert np.array_equal(gray_frame(geometry.image_msg(rgb, "rgb8")), cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
    assert np.array_equal(gray_frame(geometry.image_msg(g, "mono8")), g)
    with pytest.raises(ValueError, match="undecodable jpeg"):
        gray_frame(common_pb2.Image(width=96, height=72, encoding="jpeg", data=b"not a jpeg"))
    with pytest.raises(ValueError, match="says 100x72 but holds 96x72"):
        gray_frame(common_pb2.Image(width=100, height=72, encoding="jpeg", data=buf.tobytes()))
    with pytest.raises(ValueError, match="must be jpeg, rgb8 or mono8"):
        gray_frame(geometry.image_msg(np.zeros((4, 4), np.uint16), "16UC1"))


def test_a_restarted_tracker_takes_the_track_over_from_its_checkpoint_in_flight() -> None:
    """A tracker killed 0.8 s into a 0.6 m move (told 0.8 m) and started again 0.6 s later: the new
    pipeline takes over from the checkpoint (through JSON, as the service writes it) at its first frame
    while the drone flies — the estimate carried forward by the move under way, its covariance grown —
    and the map's anchors bring it to the truth; the track keeps its hand-over id, the move's ack is
    known to it. On the ground it waits for the next pre-flight instead."""
    import json

    p = TrackerPipeline(TrackerConfig(seed=1))
    flying = drone_pb2.DroneState(drone_id="0", flying=True)
    p.on_state("0", flying)
    p.on_video("0", frame(body(0.0), 0, 0))
    asks = p.on_handover(handover_msg(body(0.0), hid="h7")).renders
    p.on_render(asks[0], scene_view(asks[0]))
    p.on_cmd_sent(
        "0",
        drone_pb2.DroneCommand(
            header=common_pb2.Header(stamp_ns=0),
            request_id="m1",
            kind=drone_pb2.DroneCommand.KIND_MOVE,
            direction=drone_pb2.DroneCommand.DIRECTION_FORWARD,
            distance_m=0.8,
        ),
    )

    def truth_x(i: int) -> float:
        return 0.6 * min(1.0, i / 30)

    def fly(pl: TrackerPipeline, frames: range) -> tracker_pb2.TrackedPose:
        est = None
        for i in frames:
            out = pl.on_video("0", frame(body(truth_x(i)), int(i * 1e9 / 15), i))
            for ask in out.renders:
                pl.on_render(ask, scene_view(ask))
            if out.poses:
                est = out.poses[-1]
        assert est is not None
        return est

    fly(p, range(1, 13))
    snap = p.drones["0"].checkpoint()
    assert snap is not None and snap["handover_id"] == "h7" and snap["motion"] is not None
    snap = json.loads(json.dumps(snap))

    on_ground = TrackerPipeline(TrackerConfig(seed=1))
    on_ground.drone("0").resume(snap)
    out = on_ground.on_video("0", frame(body(0.0), int(21e9 / 15), 21))
    assert out.renders == [] and on_ground.drones["0"].tracker is None  # not flying: nothing taken over

    q = TrackerPipeline(TrackerConfig(seed=1))
    q.drone("0").resume(snap)
    q.on_state("0", flying)
    # frames 13..20 went by while nobody tracked; the first one after the restart asks the take-over's render
    out = q.on_video("0", frame(body(truth_x(21)), int(21e9 / 15), 21))
    assert [a.purpose for a in out.renders] == ["handover"]
    # carried forward by the move under way: nearer the truth than where the checkpoint left it
    T_ask = out.renders[0].T_world_camera @ geometry.inv_T(T_BC)
    assert abs(T_ask[0, 3] - truth_x(21)) < abs(float(snap["position_m"][0]) - truth_x(21))
    first = q.on_render(out.renders[0], scene_view(out.renders[0])).poses[0]
    assert first.handover_id == "h7"
    assert geometry.position_sigma_m(np.asarray(first.covariance)) > geometry.position_sigma_m(
        np.asarray(snap["covariance"])
    )
    est = fly(q, range(22, 50))
    assert abs(est.position_m.x - 0.6) < 0.03, est.position_m
    assert est.handover_id == "h7" and not est.lost and q.drones["0"].resumed == 1
    # the ack of the move that was under way is the track's, not "a command the tracker never saw"
    q.on_ack("0", drone_pb2.DroneCommandAck(request_id="m1", sent="forward 80", kind=drone_pb2.DroneCommand.KIND_MOVE))
    with pytest.raises(ValueError, match="does not fit"):
        q.drone("0").resume({**snap, "drone_id": "1"})


def test_a_tracker_joining_the_stream_mid_group_catches_up_from_drone_links_units(
    make_node: Callable[..., Node],
) -> None:
    """A tracker that starts (or loses a unit) between two key frames asks drone_link for the units since
    the last one (``drone/{id}/video/group``) and decodes those first: the very next unit gives a picture,
    where it would otherwise wait for the next key frame (15 units here)."""
    frames = H264Frames()  # a key frame every 15 units
    sent = [frames(body(0.0), 1_000_000 + i, i) for i in range(8)]  # seq 1..8, the first a key frame
    assert sent[0].keyframe and not any(f.keyframe for f in sent[1:])
    asked = threading.Event()

    def group(_ask: common_pb2.Header, _k: str) -> drone_pb2.DroneVideoGroup:
        asked.set()
        return drone_pb2.DroneVideoGroup(drone_id="0", frames=sent[:6])  # drone_link holds seq 1..6 so far

    link = make_node()
    link.queryable(keys.drone_video_group("0"), common_pb2.Header, group)
    tracker = TrackerService(make_node(), TrackerSettings())
    tracker.start()
    try:
        video = link.publisher(keys.drone_video("0"), drone_pb2.DroneVideoFrame)
        time.sleep(0.5)  # the subscription reaches the router
        video.put(sent[5])  # seq 6: mid-group; the tracker never saw its key frame
        track = tracker.pipeline.drones["0"]
        assert _wait(lambda: track.frames_seen >= 1, 10.0)
        assert asked.is_set() and tracker.video_catch_ups == 1
        assert track.h264 is not None and track.h264.synced and track.h264.waiting == 0
        assert track.latest_image is not None and track.latest_image.shape == (H, W)
        video.put(sent[6])  # and the stream goes on from there
        assert _wait(lambda: track.frames_seen >= 2, 10.0)
        assert track.h264.decoded == 7 and track.h264.gaps == 0  # seq 1..5 from the group, then 6, 7
    finally:
        tracker.close()
