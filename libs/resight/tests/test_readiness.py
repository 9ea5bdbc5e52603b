"""Ready means ready: what a mission still waits for, from what is heard on the bus (resight.readiness),
and ``resight status``'s collection of it over a real router."""

from __future__ import annotations

import threading
from collections.abc import Callable

import pytest
from resight import readiness
from resight.bus import keys
from resight.bus.node import Node
from resight.launcher.status import collect, format_table
from resight.runtime import Heartbeat
from resight.v1 import common_pb2, drone_pb2, map_pb2, rover_pb2


def test_waiting_for_names_each_missing_input_and_nothing_when_ready() -> None:
    h = readiness.Heard()
    assert readiness.waiting_for(h) == [
        "service mission",
        "service drone_link",
        "service tracker",
        "service map_store",
        "service rover_sensing",
        "map stats (no map store heard)",
        "a video frame of drone 0",
        "drone 0 state",
        "rover 0 pose",
    ]
    h = readiness.Heard(
        alive=set(readiness.MISSION_SERVICES),
        map_points=0,
        video_frames={"0": 3, "1": 0},
        fresh_state={"0"},
        rover_pose={"0"},
    )
    assert readiness.waiting_for(h) == ["map points (the map is empty)"]
    h.map_points = 1200
    assert readiness.waiting_for(h) == [] and readiness.summary([]) == "ready for a mission"
    # another drone of the same stack: its own video and state
    assert readiness.waiting_for(h, "1") == ["a video frame of drone 1", "drone 1 state"]
    h.flying.add("0")
    assert readiness.waiting_for(h) == ["drone 0 on the ground (it is flying)"]
    assert readiness.summary(["x", "y"]) == "not ready for a mission: waiting for x, y"


def test_video_frames_counts_only_the_drones_outgoing_video_key() -> None:
    rates = [
        ("pfx/resight/drone/0/video", True, 40),
        ("pfx/resight/drone/0/video/group", True, 5),
        ("pfx/resight/drone/0/video", False, 7),
        ("pfx/resight/drone/1/video", True, 9),
    ]
    assert readiness.video_frames(rates, keys.drone_video("0")) == 40


def test_status_says_what_the_stack_waits_for_until_it_is_ready(make_node: Callable[..., Node]) -> None:
    node = make_node()
    beats = [Heartbeat(make_node(), s, "0", period_s=0.2) for s in readiness.MISSION_SERVICES]
    for b in beats:
        b.start()
    try:
        st = collect(node, wait_s=0.6)
        waiting = st.to_json()["waiting_for"]
        assert not any(w.startswith("service") for w in waiting), waiting
        assert waiting == [
            "map stats (no map store heard)",
            "a video frame of drone 0",
            "drone 0 state",
            "rover 0 pose",
        ]
        assert st.to_json()["ready"] is False
        # the inputs arrive: a map, drone_link's video (counted in its heartbeat), the state, the rover's pose
        link = next(b for b in beats if b.service == "drone_link")
        video = link.node.publisher(keys.drone_video("0"), drone_pb2.DroneVideoFrame)
        for _ in range(3):
            video.put(drone_pb2.DroneVideoFrame(header=common_pb2.Header(stamp_ns=1)))
        pubs = (
            (make_node().publisher(keys.MAP_STATS, map_pb2.MapStats), map_pb2.MapStats(points=900, map_version=2)),
            (make_node().publisher(keys.drone_state("0"), drone_pb2.DroneState), drone_pb2.DroneState(battery_pct=80)),
            (make_node().publisher(keys.rover_pose("0"), rover_pb2.RoverPose), rover_pb2.RoverPose(rover_id="0")),
        )
        stop = threading.Event()

        def publish() -> None:  # as the services do, at their rates
            while not stop.wait(0.05):
                for pub, msg in pubs:
                    pub.put(msg)

        t = threading.Thread(target=publish, daemon=True)
        t.start()
        try:
            ready = None
            for _ in range(10):  # a window that heard every one of them (each is heard within 0.1 s)
                st = collect(node, wait_s=0.5)
                ready = st.to_json()
                if ready["ready"]:
                    break
        finally:
            stop.set()
            t.join()
        assert ready is not None and ready["ready"] is True and ready["waiting_for"] == []
        assert format_table(st).splitlines()[-1] == "drone 0: ready for a mission"
    finally:
        for b in beats:
            b.close()


def test_status_until_ready_gives_up_with_exit_code_3_naming_what_is_missing(
    make_node: Callable[..., Node],
    router: object,
    key_prefix: str,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    import argparse
    import json

    from resight.launcher import cli_status

    monkeypatch.setenv("RESIGHT_BUS_KEY_PREFIX", key_prefix)
    beats = [Heartbeat(make_node(), s, "0", period_s=0.2) for s in readiness.MISSION_SERVICES]
    for b in beats:
        b.start()
    try:
        args = argparse.Namespace(
            json=True,
            connect=router.endpoint,
            wait=0.5,
            drone="0",
            rover="0",
            until_ready=1.0,  # type: ignore[attr-defined]
        )
        assert cli_status.run(args) == 3
        out = json.loads(capsys.readouterr().out)
        assert out["ready"] is False and "rover 0 pose" in out["waiting_for"]
        assert {s["service"] for s in out["services"] if s["alive"]} >= set(readiness.MISSION_SERVICES)
        args.until_ready = -1.0
        assert cli_status.run(args) == 2 and "--until-ready must be >= 0" in capsys.readouterr().err
    finally:
        for b in beats:
            b.close()
