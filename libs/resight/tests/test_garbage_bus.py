"""Garbage on a subscribed key or a queryable, over a real router (issue 16, item 6): protobufs of the
wrong type, truncated encodings of the right one, random bytes, wrong and missing encodings, messages
the handler refuses. Each is kept from the handler, counted in the key's ``rejected`` exactly, warned
once per key and kind of problem, and valid messages sent after the garbage still arrive."""

from __future__ import annotations

import itertools
import logging
import threading
from collections import Counter as Tally
from collections.abc import Callable
from dataclasses import dataclass

import pytest
import zenoh
from google.protobuf.message import DecodeError as PbDecodeError
from google.protobuf.message import Message
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from resight.bus import codec
from resight.bus.channels import FifoChannel
from resight.bus.node import Counter, Node
from resight.testing.bus import wait_until
from resight.v1 import drone_pb2

SUB = drone_pb2.DroneState  # what the subscriber takes
REQ, REP = drone_pb2.DroneCommand, drone_pb2.DroneCommandAck  # what the queryable takes and answers

# live router: few examples, no deadline, the same examples every run
LIVE = settings(
    max_examples=30,
    deadline=None,
    database=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

NOT_TAGGED, MISMATCH, REFUSED = "not tagged", "schema mismatch", "refused"


@dataclass(frozen=True)
class Garbage:
    payload: bytes
    encoding: str | None  # None: the sender names none (zenoh/bytes)
    kind: str | None  # the kind of problem the node must name; None: it parses, the handler gets it


def kind_of(problem: str) -> str:
    """The kind a WARNING names, in the words of this test: the node's text up to the first colon."""
    head = problem.split(":", 1)[0]
    if head.startswith("payload not tagged"):
        return NOT_TAGGED
    if head.startswith("malformed"):
        return "malformed"
    return head


def parsed_or_malformed(msg_type: type[Message], payload: bytes) -> str | None:
    """The oracle for a payload tagged with the right type: protobuf itself says whether it parses."""
    try:
        msg_type.FromString(payload)
    except PbDecodeError:
        return "malformed"
    return None


def tagged(msg_type: type[Message]) -> str:
    return codec.encoding_text(msg_type)


def garbage(msg_type: type[Message], valid: st.SearchStrategy[Message]) -> st.SearchStrategy[Garbage]:
    want = codec.schema_name(msg_type)
    others = [c for n, c in sorted(codec.all_message_classes().items()) if c is not msg_type]

    @st.composite
    def wrong_type(draw: st.DrawFn) -> Garbage:
        cls = draw(st.sampled_from(others))
        try:
            msg = cls.FromString(draw(st.binary(max_size=64)))
        except PbDecodeError:
            msg = cls()
        return Garbage(msg.SerializeToString(), tagged(cls), MISMATCH)

    @st.composite
    def truncated(draw: st.DrawFn) -> Garbage:
        full = draw(valid).SerializeToString()
        if draw(st.booleans()) or not full:  # a length-delimited field that ends before its bytes do
            payload = full + b"\x12" + bytes([draw(st.integers(2, 127))]) + draw(st.binary(max_size=1))
        else:
            payload = full[: draw(st.integers(0, len(full) - 1))]
        return Garbage(payload, tagged(msg_type), parsed_or_malformed(msg_type, payload))

    random_tagged = st.binary(max_size=300).map(
        lambda b: Garbage(b, tagged(msg_type), parsed_or_malformed(msg_type, b))
    )
    other_encoding = st.one_of(
        st.none(),
        st.sampled_from(["zenoh/bytes", "text/plain", "application/json", "application/protobuf", "application/cbor"]),
        st.text("abcxyz/;:.-_", min_size=1, max_size=30).map(lambda t: "x-" + t),
        st.just(f"text/plain;{want}"),
        st.just(f"application/protobufx;{want}"),  # a look-alike prefix is not the tag
    )
    untagged = st.builds(lambda b, e: Garbage(b, e, NOT_TAGGED), st.binary(max_size=200), other_encoding)
    schema = st.text("abcRSV.v1_;:-", min_size=1, max_size=40).filter(lambda s: s != want)
    wrong_schema = st.builds(
        lambda b, s: Garbage(b, f"application/protobuf;{s}", MISMATCH), st.binary(max_size=100), schema
    )
    return st.one_of(wrong_type(), truncated(), random_tagged, untagged, wrong_schema)


finite = st.floats(allow_nan=False, allow_infinity=False, width=32)
states = st.builds(
    SUB,
    drone_id=st.text(max_size=12),
    roll_rad=finite,
    yaw_rad=st.floats(),
    battery_pct=finite,
    flying=st.booleans(),
    bad_datagrams=st.integers(0, 2**64 - 1),
)
commands = st.builds(
    REQ,
    request_id=st.text("abc123", max_size=8),
    kind=st.integers(0, 20),
    distance_m=st.floats(),
    operator=st.text(max_size=8),
)


def refused(msg_type: type[Message]) -> st.SearchStrategy[Garbage]:
    """Messages of the right type that the test's handler refuses (``ValueError``), each for its own reason."""
    field = "drone_id" if msg_type is SUB else "request_id"
    return st.integers(0, 10**6).map(
        lambda n: Garbage(msg_type(**{field: f"bad-{n}"}).SerializeToString(), tagged(msg_type), REFUSED)
    )


def put(session: zenoh.Session, key: str, g: Garbage) -> None:
    kwargs = {"encoding": g.encoding} if g.encoding is not None else {}
    session.put(key, g.payload, congestion_control=zenoh.CongestionControl.BLOCK, **kwargs)


def rejected(node: Node, key: str) -> Counter:
    return next(c for c in node.counters() if c.key == node.key(key) and not c.outgoing)


def warnings_by_kind(caplog: pytest.LogCaptureFixture, key: str) -> Tally[str]:
    return Tally(
        kind_of(str(r.args[1]))
        for r in caplog.records
        if r.levelno == logging.WARNING and isinstance(r.args, tuple) and r.args and r.args[0] == key
    )


def test_garbage_on_a_subscribed_key(make_node: Callable[..., Node], caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="resight.bus.node")
    sub, pub = make_node(), make_node()
    got: list[bytes] = []
    cond = threading.Condition()

    def handler(msg: drone_pb2.DroneState, _key: str) -> None:
        with cond:
            got.append(msg.SerializeToString(deterministic=True))
            cond.notify_all()
        if msg.drone_id.startswith("bad-"):
            raise ValueError(f"drone {msg.drone_id!r} is not ours")

    sub.subscribe("garbage/state", SUB, handler, channel=FifoChannel(4096))
    key = pub.key("garbage/state")
    hello = SUB(drone_id="hello")
    assert wait_until(lambda: put(pub.session, key, Garbage(hello.SerializeToString(), tagged(SUB), None)) or got)
    counter = rejected(sub, "garbage/state")
    assert counter.rejected == 0
    serial = itertools.count()
    seen: set[str] = set()

    @LIVE
    @given(st.lists(st.one_of(garbage(SUB, states), refused(SUB)), min_size=1, max_size=6))
    def run(batch: list[Garbage]) -> None:
        with cond:
            start, before = len(got), counter.rejected
        for g in batch:
            put(pub.session, key, g)
        sentinel = SUB(drone_id=f"sentinel-{next(serial)}", battery_pct=42.5)
        put(pub.session, key, Garbage(sentinel.SerializeToString(), tagged(SUB), None))
        want_last = sentinel.SerializeToString(deterministic=True)
        with cond:
            assert cond.wait_for(lambda: got[-1:] == [want_last], timeout=10.0), "the valid message after garbage"
            delivered = got[start:]
        # the handler saw exactly what parses as a DroneState, in order, then the valid message
        expected = [
            SUB.FromString(g.payload).SerializeToString(deterministic=True) for g in batch if g.kind in (None, REFUSED)
        ]
        assert delivered == [*expected, want_last]
        assert counter.rejected - before == sum(g.kind is not None for g in batch)
        seen.update(g.kind for g in batch if g.kind is not None)

    run()
    assert seen >= {NOT_TAGGED, MISMATCH, "malformed", REFUSED}  # every kind was met
    assert warnings_by_kind(caplog, key) == {k: 1 for k in seen}


def test_garbage_to_a_queryable(make_node: Callable[..., Node], caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="resight.bus.node")
    srv, cli = make_node(), make_node()
    handled: list[bytes] = []

    def answer(req: drone_pb2.DroneCommand, _key: str) -> drone_pb2.DroneCommandAck:
        handled.append(req.SerializeToString(deterministic=True))
        if req.request_id.startswith("bad-"):
            raise ValueError(f"request {req.request_id!r} refused")
        return REP(request_id=req.request_id, sent=f"kind {req.kind}")

    srv.queryable("garbage/cmd", REQ, answer)
    key = cli.key("garbage/cmd")
    assert wait_until(lambda: _answerable(cli, "garbage/cmd"))
    counter = rejected(srv, "garbage/cmd")
    before_all = counter.rejected
    seen: set[str] = set()

    @LIVE
    @given(st.one_of(garbage(REQ, commands), refused(REQ)))
    def run(g: Garbage) -> None:
        before, n_handled = counter.rejected, len(handled)
        kwargs = {"encoding": g.encoding} if g.encoding is not None else {}
        replies = list(cli.session.get(key, payload=g.payload, timeout=5.0, **kwargs))
        assert len(replies) == 1
        reply = replies[0]
        if g.kind is None:  # it parses: the handler answers it
            assert reply.ok is not None
            ack = codec.decode(reply.ok.payload.to_bytes(), reply.ok.encoding, REP)
            assert ack.request_id == REQ.FromString(g.payload).request_id
        else:  # an error reply that names the problem
            assert reply.err is not None
            text = reply.err.payload.to_string()
            assert g.kind in text, text
        assert len(handled) - n_handled == (g.kind in (None, REFUSED))
        # a payload that does not decode and a request the handler refused: each counted
        assert counter.rejected - before == (g.kind is not None)
        if g.kind is not None:
            seen.add(g.kind)
        # a valid query after the garbage is still answered
        assert cli.request("garbage/cmd", REQ(request_id="ok", kind=1), REP, timeout_s=5.0).sent == "kind 1"

    run()
    assert seen == {NOT_TAGGED, MISMATCH, "malformed", REFUSED}
    assert counter.rejected - before_all >= 4
    assert warnings_by_kind(caplog, key) == {k: 1 for k in seen}


def _answerable(node: Node, key: str) -> bool:
    try:
        node.request(key, REQ(request_id="hello"), REP, timeout_s=1.0)
    except Exception:
        return False
    return True


def test_a_handler_that_crashes_is_logged_and_the_subscriber_goes_on(
    make_node: Callable[..., Node], caplog: pytest.LogCaptureFixture
) -> None:
    sub, pub = make_node(), make_node()
    got: list[str] = []
    arrived = threading.Event()

    def handler(msg: drone_pb2.DroneState, _key: str) -> None:
        if msg.drone_id == "boom":
            raise RuntimeError("a bug, not bad input")
        got.append(msg.drone_id)
        if msg.drone_id == "after":
            arrived.set()

    sub.subscribe("garbage/crash", SUB, handler, channel=FifoChannel(64))
    key = pub.key("garbage/crash")
    assert wait_until(
        lambda: put(pub.session, key, Garbage(SUB(drone_id="hi").SerializeToString(), tagged(SUB), None)) or got
    )
    for drone_id in ("boom", "boom", "after"):
        put(pub.session, key, Garbage(SUB(drone_id=drone_id).SerializeToString(), tagged(SUB), None))
    assert arrived.wait(10.0)
    assert got[-1] == "after" and "boom" not in got
    errors = [r for r in caplog.records if r.levelno == logging.ERROR and "handler for" in r.getMessage()]
    assert len(errors) == 2 and all(r.exc_info for r in errors)  # a bug is logged each time, with its traceback
    assert rejected(sub, "garbage/crash").rejected == 0  # it is not bad input


def test_garbage_under_a_wildcard_is_warned_once_per_concrete_key(
    make_node: Callable[..., Node], caplog: pytest.LogCaptureFixture
) -> None:
    """A subscriber on ``garbage/*/state`` (as the tracker's on ``drone/*/handover``): garbage on two keys
    under it is warned once on each key, all of it counted on the subscription's counter."""
    caplog.set_level(logging.WARNING, logger="resight.bus.node")
    sub, pub = make_node(), make_node()
    got: list[str] = []
    sub.subscribe("garbage/*/state", SUB, lambda m, _k: got.append(m.drone_id), channel=FifoChannel(256))
    hello = Garbage(SUB(drone_id="hello").SerializeToString(), tagged(SUB), None)
    assert wait_until(lambda: put(pub.session, pub.key("garbage/a/state"), hello) or got)
    counter = rejected(sub, "garbage/*/state")
    before = counter.rejected
    for _ in range(3):
        for k in ("a", "b"):
            put(pub.session, pub.key(f"garbage/{k}/state"), Garbage(b"\xff\xff", tagged(SUB), "malformed"))
    put(pub.session, pub.key("garbage/b/state"), Garbage(SUB(drone_id="end").SerializeToString(), tagged(SUB), None))
    assert wait_until(lambda: got[-1:] == ["end"])
    assert counter.rejected - before == 6
    for k in ("a", "b"):
        assert warnings_by_kind(caplog, pub.key(f"garbage/{k}/state")) == {"malformed": 1}
