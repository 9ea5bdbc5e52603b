"""The map store: durable acks (kill -9), idempotence, bad input, corrections, drone scenes."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from resight.bus import keys
from resight.bus.channels import FifoChannel
from resight.bus.node import Node, RequestError
from resight.geometry import T_to_pose, image_msg, intrinsics, make_T
from resight.settings import BusSettings
from resight.testing.bus import Router
from resight.v1 import common_pb2, map_pb2
from resight_map_store.service import MapStoreService
from resight_map_store.settings import MapStoreSettings

INTR = intrinsics(80, 60, 70.0, 70.0, 39.5, 29.5)


def plane_keyframe(
    kid: str,
    T_world_camera: npt.NDArray[np.float64],
    depth_m: float = 2.0,
    seed: int = 0,
    color: tuple[int, int, int] | None = None,
    drone: bool = False,
) -> map_pb2.MapKeyframe:
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 255, (60, 80, 3), dtype=np.uint8) if color is None else np.full((60, 80, 3), color, np.uint8)
    kf = map_pb2.MapKeyframe(
        header=common_pb2.Header(stamp_ns=1, frame_id="world"),
        keyframe_id=kid,
        vehicle_id="drone/0" if drone else "rover/0",
        source=map_pb2.MapKeyframe.SOURCE_DRONE if drone else map_pb2.MapKeyframe.SOURCE_ROVER,
        T_world_camera=T_to_pose(T_world_camera),
        intrinsics=INTR,
        color=image_msg(rgb, "rgb8"),
        depth_scale=1000.0,
    )
    if not drone:
        kf.depth.CopyFrom(image_msg(np.full((60, 80), int(depth_m * 1000), np.uint16), "16UC1"))
    return kf


def _stats(node: Node, timeout_s: float = 2.0) -> map_pb2.MapStats:
    return node.request(
        keys.MAP_QUERY,
        map_pb2.MapQuery(kind=map_pb2.MapQuery.KIND_STATS),
        map_pb2.MapAnswer,
        timeout_s=timeout_s,
    ).stats


def _wait(pred: Callable[[], bool], timeout_s: float = 10.0) -> None:
    """Until ``pred`` holds; a query in it that times out (a store busy fusing) is asked again."""
    t0 = time.monotonic()
    while True:
        try:
            if pred():
                return
        except RequestError:
            pass
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError("condition not met in time")
        time.sleep(0.05)


@pytest.fixture
def store(make_node: Callable[..., Node], tmp_path: Path) -> Iterator[MapStoreService]:
    svc = MapStoreService(make_node(), MapStoreSettings(db=tmp_path / "map.sqlite", voxel_m=0.02, stats_period_s=0.2))
    svc.start()
    yield svc
    svc.close()


def test_ack_idempotent_and_bad_input(store: MapStoreService, make_node: Callable[..., Node]) -> None:
    client = make_node()
    kf = plane_keyframe("k1", np.eye(4))
    a = client.request(keys.MAP_KEYFRAME, kf, map_pb2.KeyframeAck)
    assert a.stored and a.keyframe_id == "k1" and not a.error
    b = client.request(keys.MAP_KEYFRAME, kf, map_pb2.KeyframeAck)  # re-sent: acked, stored once
    assert b.stored and store.db.count() == 1
    bad = plane_keyframe("k2", np.eye(4))
    bad.depth.width = 40  # size no longer matches the data
    c = client.request(keys.MAP_KEYFRAME, bad, map_pb2.KeyframeAck)
    assert not c.stored and "depth" in c.error and "k2" in c.error
    singular = plane_keyframe("k3", np.eye(4))
    singular.T_world_camera.orientation.w = 0.0
    singular.T_world_camera.orientation.x = 0.0
    d = client.request(keys.MAP_KEYFRAME, singular, map_pb2.KeyframeAck)
    assert not d.stored and "T_world_camera" in d.error
    assert store.db.ids() == ["k1"]
    _wait(lambda: _stats(client).points > 0)
    s = _stats(client)
    assert s.keyframes == 1 and s.rover_keyframes == 1 and s.voxel_m == pytest.approx(0.02)
    # the plane at z = 2 m spans ±(40/70)·2 m in x
    assert s.min_corner_m.z == pytest.approx(2.0, abs=0.02) and s.max_corner_m.x == pytest.approx(1.1, abs=0.05)


def test_correction_reintegrates_and_region_query(store: MapStoreService, make_node: Callable[..., Node]) -> None:
    client = make_node()
    assert client.request(keys.MAP_KEYFRAME, plane_keyframe("a", np.eye(4)), map_pb2.KeyframeAck).stored
    assert client.request(
        keys.MAP_KEYFRAME, plane_keyframe("b", make_T(np.eye(3), (5, 0, 0)), seed=1), map_pb2.KeyframeAck
    ).stored
    _wait(lambda: _stats(client).keyframes == 2)
    q = map_pb2.MapQuery(kind=map_pb2.MapQuery.KIND_REGION)
    q.min_corner_m.x, q.min_corner_m.y, q.min_corner_m.z = -2, -2, 0
    q.max_corner_m.x, q.max_corner_m.y, q.max_corner_m.z = 2, 2, 3
    before = client.request(keys.MAP_QUERY, q, map_pb2.MapAnswer)
    assert before.count > 100
    v0 = before.stats.map_version
    pub = client.publisher(keys.MAP_CORRECTION, map_pb2.PoseCorrection, sensor=False)
    corr = map_pb2.PoseCorrection(
        vehicle_id="rover/0", keyframe_ids=["a"], T_world_camera=[T_to_pose(make_T(np.eye(3), (0, 0, 0.5)))]
    )
    _wait(pub.matched)  # the map store's subscription has reached this publisher: the put is not lost
    pub.put(corr)
    _wait(lambda: _stats(client).map_version > v0 + 1)
    after = client.request(keys.MAP_QUERY, q, map_pb2.MapAnswer)
    z = np.frombuffer(after.points_xyz_f32, "<f4").reshape(-1, 3)[:, 2]
    assert np.median(z) == pytest.approx(2.5, abs=0.02)  # keyframe "a" re-integrated 0.5 m further
    bad = map_pb2.MapQuery(kind=map_pb2.MapQuery.KIND_REGION)
    bad.min_corner_m.x = 1.0
    with pytest.raises(RequestError, match="min <= max"):
        client.request(keys.MAP_QUERY, bad, map_pb2.MapAnswer)


def test_drone_scene_recolours_what_it_sees(store: MapStoreService, make_node: Callable[..., Node]) -> None:
    client = make_node()
    assert client.request(
        keys.MAP_KEYFRAME, plane_keyframe("r", np.eye(4), color=(0, 0, 255)), map_pb2.KeyframeAck
    ).stored
    _wait(lambda: _stats(client).points > 0)
    drone = plane_keyframe("d", make_T(np.eye(3), (0.3, 0, 0.5)), color=(255, 0, 0), drone=True)
    assert client.request(keys.MAP_KEYFRAME, drone, map_pb2.KeyframeAck).stored
    _wait(lambda: _stats(client).drone_keyframes == 1)
    q = map_pb2.MapQuery(
        kind=map_pb2.MapQuery.KIND_VISIBLE_POINTS,
        T_world_camera=T_to_pose(make_T(np.eye(3), (0.3, 0, 0.5))),
        intrinsics=INTR,
    )
    ans = client.request(keys.MAP_QUERY, q, map_pb2.MapAnswer)
    c = np.frombuffer(ans.colors_rgb8, np.uint8).reshape(-1, 3)
    assert ans.count > 100 and np.median(c[:, 0]) > 120 and np.median(c[:, 2]) < 135  # red from the drone
    everything = map_pb2.MapQuery(kind=map_pb2.MapQuery.KIND_REGION)
    everything.min_corner_m.x = everything.min_corner_m.y = everything.min_corner_m.z = -10
    everything.max_corner_m.x = everything.max_corner_m.y = everything.max_corner_m.z = 10
    allc = np.frombuffer(client.request(keys.MAP_QUERY, everything, map_pb2.MapAnswer).colors_rgb8, np.uint8).reshape(
        -1, 3
    )
    assert (allc[:, 2] > 200).any()  # parts the drone did not see keep the rover's blue


@pytest.mark.slow
def test_kill9_loses_no_acknowledged_keyframe(router: Router, key_prefix: str, tmp_path: Path) -> None:
    db = tmp_path / "map.sqlite"
    env = dict(
        os.environ,
        RESIGHT_BUS_CONNECT=router.endpoint,
        RESIGHT_BUS_KEY_PREFIX=key_prefix,
        RESIGHT_MAP_STORE_DB=str(db),
        RESIGHT_MAP_STORE_VOXEL_M="0.02",
        RESIGHT_RUN_DIR=str(tmp_path),
        RESIGHT_DATA_DIR=str(tmp_path),
        RESIGHT_INSTANCE="kill9",
    )

    def spawn() -> subprocess.Popen[bytes]:
        return subprocess.Popen(
            [sys.executable, "-m", "resight_map_store"],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )

    client = Node(BusSettings(mode="client", connect=[router.endpoint], key_prefix=key_prefix))
    published: list[map_pb2.MapStats] = []
    client.subscribe(keys.MAP_STATS, map_pb2.MapStats, lambda m, _k: published.append(m), channel=FifoChannel(1000))
    proc = spawn()
    try:
        _wait(lambda: _ping(client), timeout_s=60)
        acked: list[str] = []
        stop = threading.Event()

        def stream() -> None:
            i = 0
            while not stop.is_set():
                kid = f"kf{i:04d}"
                try:
                    ack = client.request(
                        keys.MAP_KEYFRAME,
                        plane_keyframe(kid, make_T(np.eye(3), (0.1 * i, 0, 0)), seed=i),
                        map_pb2.KeyframeAck,
                        timeout_s=2,
                    )
                except RequestError:
                    return  # the store is gone
                if ack.stored:
                    acked.append(kid)
                i += 1

        t = threading.Thread(target=stream)
        t.start()
        _wait(lambda: len(acked) >= 15, timeout_s=60)
        os.kill(proc.pid, signal.SIGKILL)  # mid-stream: queries are in flight
        version_before = max(m.map_version for m in published)
        proc.wait(timeout=10)
        stop.set()
        t.join(timeout=10)
        n_acked = len(acked)
        assert n_acked >= 15
        with sqlite3.connect(db) as con:
            stored = {r[0] for r in con.execute("SELECT keyframe_id FROM keyframes")}
        assert set(acked) <= stored, f"lost acknowledged keyframes: {sorted(set(acked) - stored)}"
        proc = spawn()  # restart: the map comes back from the database
        _wait(lambda: _ping(client), timeout_s=60)
        _wait(lambda: _stats(client).keyframes == len(stored), timeout_s=60)
        s = _stats(client)
        assert s.points > 1000 and s.keyframes >= n_acked
        # the rebuilt map's version is above every one before the kill: the renderer's and the tracker's
        # copies (which ignore versions older than the last reset's) take it
        assert s.map_version > version_before
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
        client.close()


def _ping(node: Node) -> bool:
    try:
        _stats(node, timeout_s=1.0)
        return True
    except RequestError:
        return False


def _reset(node: Node, reason: str = "test") -> map_pb2.MapResetAck:
    return node.request(keys.MAP_RESET, map_pb2.MapReset(request_id="r1", reason=reason), map_pb2.MapResetAck)


def test_reset_forgets_everything_also_after_a_restart(make_node: Callable[..., Node], tmp_path: Path) -> None:
    settings = MapStoreSettings(db=tmp_path / "map.sqlite", voxel_m=0.02, stats_period_s=0.2)
    store = MapStoreService(make_node(), settings)
    store.start()
    client = make_node()
    published: list[map_pb2.MapStats] = []
    client.subscribe(keys.MAP_STATS, map_pb2.MapStats, lambda m, _k: published.append(m), channel=FifoChannel(1000))
    try:
        for i in range(3):
            kf = plane_keyframe(f"k{i}", make_T(np.eye(3), (i, 0, 0)), seed=i)
            assert client.request(keys.MAP_KEYFRAME, kf, map_pb2.KeyframeAck).stored
        _wait(lambda: _stats(client).keyframes == 3)
        before = _stats(client)
        assert before.points > 1000
        ack = _reset(client)
        assert ack.done and not ack.error and ack.request_id == "r1"
        assert ack.map_version > before.map_version  # copies notice the change
        after = _stats(client)
        assert after.points == 0 and after.keyframes == 0 and after.rover_keyframes == 0
        assert after.map_version == ack.map_version
        assert store.db.count() == 0
        # the stats went out at once (not at the next period)
        _wait(lambda: any(m.map_version == ack.map_version and m.points == 0 for m in published), 1.0)
        # the store keeps working: a new keyframe goes into the new map
        assert client.request(keys.MAP_KEYFRAME, plane_keyframe("n0", np.eye(4)), map_pb2.KeyframeAck).stored
        _wait(lambda: _stats(client).keyframes == 1)
        assert _stats(client).map_version > ack.map_version
        assert _reset(client, "again").done
        last_version = _stats(client).map_version
    finally:
        store.close()
        store.node.close()  # its queryables go with its session: only the restarted store answers
    # a restart on the same database finds nothing
    with sqlite3.connect(tmp_path / "map.sqlite") as con:
        assert con.execute("SELECT COUNT(*) FROM keyframes").fetchone()[0] == 0
    again = MapStoreService(make_node(), settings)
    again.start()
    try:
        assert again.db.count() == 0
        time.sleep(0.5)  # the start-up rebuild ran
        s = _stats(client)
        assert s.keyframes == 0 and s.points == 0
        # and its versions go on above the last one before (copies ignore a version older than the last reset's)
        assert s.map_version > last_version
    finally:
        again.close()


def test_a_keyframe_queued_before_a_reset_never_comes_back(
    store: MapStoreService, make_node: Callable[..., Node], monkeypatch: pytest.MonkeyPatch
) -> None:
    client = make_node()
    _wait(lambda: _ping(client))
    # hold the integrator inside a rebuild, so the next keyframe waits in its queue over the reset
    go, holding = threading.Event(), threading.Event()
    rebuild = store._rebuild

    def held_rebuild() -> None:
        holding.set()
        go.wait(10.0)
        rebuild()

    monkeypatch.setattr(store, "_rebuild", held_rebuild)
    store._work.put("rebuild")
    assert holding.wait(5.0)
    old = plane_keyframe("old", make_T(np.eye(3), (3, 0, 0)))
    assert client.request(keys.MAP_KEYFRAME, old, map_pb2.KeyframeAck).stored  # acked, still queued
    assert not store._work.empty()
    assert _reset(client).done
    new = plane_keyframe("new", np.eye(4), seed=1)
    assert client.request(keys.MAP_KEYFRAME, new, map_pb2.KeyframeAck).stored
    go.set()
    _wait(lambda: _stats(client).keyframes >= 1)  # "new" was integrated, so "old" (before it) was seen
    time.sleep(0.3)
    s = _stats(client)
    assert s.keyframes == 1 and store.db.ids() == ["new"]
    assert s.max_corner_m.x < 1.5  # the plane of "old" spans x ≈ 1.9 … 4.1 m: nothing of it is left
