"""Two real Zenoh client sessions through a router on a free loopback port."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import pytest
from resight.bus import FifoChannel, NobodyAnswers, RequestError, codec, keys
from resight.bus.node import Node
from resight.testing.bus import wait_until
from resight.v1 import common_pb2, drone_pb2, map_pb2


def _state(i: int) -> drone_pb2.DroneState:
    return drone_pb2.DroneState(
        header=common_pb2.Header(stamp_ns=1000 + i, frame_id="drone/0/body"),
        drone_id="0",
        yaw_rad=0.1 * i,
        height_m=1.5 + i,
        battery_pct=90 - i,
    )


def test_pub_sub_in_order_with_values(make_node: Callable[..., Node]) -> None:
    a, b = make_node(), make_node()
    got: list[drone_pb2.DroneState] = []
    keys_seen: set[str] = set()
    done = threading.Event()

    def on_state(msg: drone_pb2.DroneState, key: str) -> None:
        got.append(msg)
        keys_seen.add(key)
        if len(got) == 20:
            done.set()

    b.subscribe(keys.drone_state("0"), drone_pb2.DroneState, on_state, channel=FifoChannel(100))
    pub = a.publisher(keys.drone_state("0"), drone_pb2.DroneState, sensor=False)
    assert wait_until(lambda: _matched(a, b, pub), 5.0)
    for i in range(20):
        pub.put(_state(i))
    assert done.wait(5.0), f"received {len(got)} of 20"
    assert [m.header.stamp_ns for m in got] == [1000 + i for i in range(20)]
    assert got[7].height_m == pytest.approx(8.5)
    assert got[7].battery_pct == pytest.approx(83)
    # keys reach the handler with the test prefix applied
    assert keys_seen == {a.key(keys.drone_state("0"))}
    assert keys_seen.pop().endswith("resight/drone/0/state")


def _matched(a: Node, b: Node, pub: object) -> bool:
    # A put before the subscription reaches the router is lost: wait for the publisher to match.
    status = pub._pub.matching_status  # type: ignore[attr-defined]
    return bool(status.matching)


def test_query_reply_and_error_reply(make_node: Callable[..., Node]) -> None:
    server, client = make_node(), make_node()

    def answer(q: map_pb2.MapQuery, key: str) -> map_pb2.MapAnswer:
        if q.kind == map_pb2.MapQuery.KIND_UNSPECIFIED:
            raise ValueError("kind is unspecified")
        return map_pb2.MapAnswer(count=q.max_points * 2, stats=map_pb2.MapStats(keyframes=7))

    server.queryable(keys.MAP_QUERY, map_pb2.MapQuery, answer)
    req = map_pb2.MapQuery(kind=map_pb2.MapQuery.KIND_STATS, max_points=21)
    ans = _retry(lambda: client.request(keys.MAP_QUERY, req, map_pb2.MapAnswer, timeout_s=2.0))
    assert ans.count == 42 and ans.stats.keyframes == 7
    with pytest.raises(RequestError, match="kind is unspecified"):
        client.request(keys.MAP_QUERY, map_pb2.MapQuery(), map_pb2.MapAnswer, timeout_s=2.0)
    # a request of the wrong schema is refused by the queryable, naming both schemas
    mismatch = "schema mismatch: got resight.v1.MapStats, expected resight.v1.MapQuery"
    with pytest.raises(RequestError, match=mismatch):
        client.request(keys.MAP_QUERY, map_pb2.MapStats(), map_pb2.MapAnswer, timeout_s=2.0)


def _retry(fn: Callable[[], map_pb2.MapAnswer], timeout_s: float = 5.0) -> map_pb2.MapAnswer:
    """``fn`` again while the queryable's declaration has not reached the router yet (nobody answers)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return fn()
        except NobodyAnswers:
            if time.monotonic() > deadline:
                raise


def test_nobody_answers_is_said_at_once_and_a_timeout_only_after_the_timeout(make_node: Callable[..., Node]) -> None:
    server, client = make_node(), make_node()
    key = client.key(keys.MAP_QUERY)
    t0 = time.monotonic()
    with pytest.raises(NobodyAnswers, match=f"^nobody answers on {key}$"):
        client.request(keys.MAP_QUERY, map_pb2.MapQuery(), map_pb2.MapAnswer, timeout_s=5.0)
    assert time.monotonic() - t0 < 1.0  # not the 5 s timeout
    # a queryable that takes longer than the asker waits: the timeout, named as such
    release, entered = threading.Event(), threading.Event()

    def slow(q: map_pb2.MapQuery, _k: str) -> map_pb2.MapAnswer:
        entered.set()
        release.wait(10.0)
        return map_pb2.MapAnswer()

    server.queryable(keys.MAP_QUERY, map_pb2.MapQuery, slow)
    try:
        while True:  # until the queryable's declaration has reached the router
            t0 = time.monotonic()
            try:
                client.request(keys.MAP_QUERY, map_pb2.MapQuery(), map_pb2.MapAnswer, timeout_s=0.5)
            except NobodyAnswers:
                assert time.monotonic() - t0 < 0.4
                assert not entered.is_set()
                continue
            except RequestError as exc:
                assert entered.is_set()
                assert str(exc) == f"no reply on {key} within 0.5 s"
                assert time.monotonic() - t0 >= 0.5
                break
            raise AssertionError("the slow queryable answered within 0.5 s")
    finally:
        release.set()


def test_wrong_schema_and_garbage_dropped_with_one_warning_each(
    make_node: Callable[..., Node], caplog: pytest.LogCaptureFixture
) -> None:
    a, b = make_node(), make_node()
    got: list[int] = []
    ch = b.subscribe(
        keys.drone_state("1"),
        drone_pb2.DroneState,
        lambda m, k: got.append(m.header.stamp_ns),
        channel=FifoChannel(100),
    )
    raw_key = a.key(keys.drone_state("1"))
    good = a.publisher(keys.drone_state("1"), drone_pb2.DroneState, sensor=False)
    assert wait_until(lambda: _matched(a, b, good), 5.0)
    wrong, wrong_enc = codec.encode(map_pb2.MapStats(keyframes=3))
    with caplog.at_level(logging.WARNING, logger="resight.bus.node"):
        for _ in range(3):
            a.session.put(raw_key, wrong, encoding=wrong_enc)
            a.session.put(raw_key, b"\xff\xff\xff garbage", encoding=codec.encoding_for(drone_pb2.DroneState))
        good.put(_state(5))
        assert wait_until(lambda: got == [1005], 5.0)
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len([w for w in warnings if "schema mismatch" in w]) == 1, warnings
    assert len([w for w in warnings if "malformed" in w]) == 1, warnings
    assert all(raw_key in w for w in warnings)
    assert ch.accepted == 7


def test_unsubscribe_stops_the_router_sending_and_a_new_subscribe_counts_on(make_node: Callable[..., Node]) -> None:
    a, b = make_node(), make_node()
    got: list[int] = []
    key = keys.drone_state("2")

    def on_state(m: drone_pb2.DroneState, _k: str) -> None:
        got.append(m.header.stamp_ns)

    ch = b.subscribe(key, drone_pb2.DroneState, on_state, channel=FifoChannel(100))
    pub = a.publisher(key, drone_pb2.DroneState, sensor=False)
    assert wait_until(lambda: _matched(a, b, pub), 5.0)
    pub.put(_state(1))
    assert wait_until(lambda: got == [1001], 5.0)
    worker = f"sub:{b.key(key)}"
    assert any(t.name == worker for t in threading.enumerate())

    b.unsubscribe(ch)
    assert wait_until(lambda: not _matched(a, b, pub), 5.0)  # the router has nobody to send them to
    assert ch.closed and not any(t.name == worker for t in threading.enumerate())
    for i in range(2, 6):
        pub.put(_state(i))
    with pytest.raises(ValueError, match="not a channel of a current subscription"):
        b.unsubscribe(ch)
    (counter,) = [c for c in b.counters() if c.key == b.key(key) and not c.outgoing]
    assert counter.count == 1 and got == [1001]

    b.subscribe(key, drone_pb2.DroneState, on_state, channel=FifoChannel(100))
    assert wait_until(lambda: _matched(a, b, pub), 5.0)
    pub.put(_state(9))
    assert wait_until(lambda: got == [1001, 1009], 5.0)  # none of the puts while unsubscribed
    assert counter.count == 2  # the key's counter goes on
