"""A process's typed endpoints on the bus, with rate counters and bad-input handling.

``Node`` owns one Zenoh session. Subscribers and queryables hand samples from Zenoh's threads to
a worker thread through a bounded channel, decode them there, and call the handler. A payload
that does not decode (malformed, wrong schema, untagged) is dropped with one WARNING per key and
problem; the handler never sees it and the process keeps running.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import zenoh
from google.protobuf.message import Message

from resight.bus import codec
from resight.bus.channels import Closed, FifoChannel, RingChannel, _Channel
from resight.settings import BusSettings
from resight.v1 import health_pb2

log = logging.getLogger(__name__)

M = TypeVar("M", bound=Message)
R = TypeVar("R", bound=Message)


class RequestError(RuntimeError):
    """A query that got no usable reply (timeout, error reply, undecodable reply)."""


class NobodyAnswers(RequestError):
    """A query that no queryable received (none declared on its key, or none reachable)."""


@dataclass
class Counter:
    key: str
    outgoing: bool
    count: int = 0
    bytes: int = 0
    rejected: int = 0
    channel: _Channel[Any] | None = None
    _last_count: int = 0
    _last_t: float = field(default_factory=time.monotonic)
    rate_hz: float = 0.0

    def add(self, nbytes: int) -> None:
        self.count += 1
        self.bytes += nbytes

    def sample_rate(self, now: float) -> float:
        dt = now - self._last_t
        if dt > 0:
            self.rate_hz = (self.count - self._last_count) / dt
        self._last_count, self._last_t = self.count, now
        return self.rate_hz

    def to_proto(self) -> health_pb2.TopicRate:
        return health_pb2.TopicRate(
            key=self.key,
            outgoing=self.outgoing,
            rate_hz=self.rate_hz,
            count=self.count,
            bytes=self.bytes,
            dropped=self.channel.dropped if self.channel is not None else 0,
            rejected=self.rejected,
        )


class Publisher(Generic[M]):
    """A declared publisher of one message type on one key."""

    def __init__(self, node: Node, key: str, msg_type: type[M], *, sensor: bool) -> None:
        self.key = key
        self.msg_type = msg_type
        self._encoding = codec.encoding_for(msg_type)
        self._counter = node._counter(key, outgoing=True)
        cc = zenoh.CongestionControl.DROP if sensor else zenoh.CongestionControl.BLOCK
        prio = zenoh.Priority.DATA if sensor else zenoh.Priority.INTERACTIVE_HIGH
        self._pub = node.session.declare_publisher(
            key, encoding=self._encoding, congestion_control=cc, priority=prio, express=not sensor
        )

    def put(self, msg: M) -> None:
        if not isinstance(msg, self.msg_type):
            raise TypeError(f"{self.key} publishes {codec.schema_name(self.msg_type)}, got {type(msg)}")
        data = msg.SerializeToString()
        self._pub.put(data)
        self._counter.add(len(data))

    def put_bytes(self, data: bytes) -> None:
        """Publish an already-serialized payload of this publisher's type."""
        self._pub.put(data)
        self._counter.add(len(data))

    def matched(self) -> bool:
        """Whether anyone subscribes (the router has a matching subscriber): a publisher whose messages
        cost work to make (a preview to encode) makes them only then."""
        status: Any = self._pub.matching_status  # a MatchingStatus at run time (the stub says bool)
        return bool(status.matching)

    def undeclare(self) -> None:
        self._pub.undeclare()  # type: ignore[no-untyped-call]


class Node:
    """One Zenoh session with typed, counted endpoints. Use as a context manager or ``close()``."""

    def __init__(self, settings: BusSettings | None = None, session: zenoh.Session | None = None) -> None:
        self.settings = settings or BusSettings()
        self.session = session if session is not None else zenoh.open(self.settings.zenoh_config())
        self._owns_session = session is None
        self._counters: dict[tuple[str, bool], Counter] = {}
        self._warned: set[tuple[str, str]] = set()
        self._threads: list[threading.Thread] = []
        self._channels: list[_Channel[Any]] = []
        self._entities: list[Any] = []
        self._subscriptions: dict[int, tuple[Any, threading.Thread]] = {}
        self._lock = threading.Lock()
        self.closed = threading.Event()

    # -- helpers ------------------------------------------------------------------------------
    def key(self, key: str) -> str:
        return self.settings.key(key)

    def _counter(self, key: str, outgoing: bool) -> Counter:
        with self._lock:
            c = self._counters.get((key, outgoing))
            if c is None:
                c = self._counters[(key, outgoing)] = Counter(key, outgoing)
            return c

    def counters(self) -> list[Counter]:
        with self._lock:
            return list(self._counters.values())

    def warn_once(self, key: str, problem: str) -> None:
        """One WARNING per (key, kind of problem); later ones are only counted. The kind is the text up to
        the first colon: a payload that does not decode is one of three kinds (:class:`codec.DecodeError`),
        anything a subscriber's handler refuses (``ValueError``) one more, whatever the reason."""
        kind = problem.split(":", 1)[0]
        with self._lock:
            if (key, kind) in self._warned:
                return
            self._warned.add((key, kind))
        log.warning("dropped a message on %s: %s", key, problem)

    def _spawn(self, name: str, target: Callable[[], None]) -> threading.Thread:
        t = threading.Thread(target=target, name=name, daemon=True)
        t.start()
        self._threads.append(t)
        return t

    # -- endpoints ----------------------------------------------------------------------------
    def publisher(self, key: str, msg_type: type[M], *, sensor: bool = True) -> Publisher[M]:
        """``sensor=True``: drop under congestion (streams); False: block and send express (commands)."""
        return Publisher(self, self.key(key), msg_type, sensor=sensor)

    def subscribe(
        self,
        key_expr: str,
        msg_type: type[M],
        handler: Callable[[M, str], None],
        *,
        channel: _Channel[zenoh.Sample] | None = None,
    ) -> _Channel[zenoh.Sample]:
        """Call ``handler(msg, key)`` on a worker thread for each valid sample on ``key_expr``.

        The default channel is a ``RingChannel(1)`` (sensor stream: keep only the newest).
        """
        key_expr = self.key(key_expr)
        ch: _Channel[zenoh.Sample] = channel if channel is not None else RingChannel(1)
        counter = self._counter(key_expr, outgoing=False)
        counter.channel = ch
        self._channels.append(ch)

        def worker() -> None:
            while True:
                try:
                    sample = ch.get(0.5)
                except Closed:
                    return
                if sample is None:
                    continue
                key = str(sample.key_expr)
                payload = sample.payload.to_bytes()
                counter.add(len(payload))
                try:
                    msg = codec.decode(payload, sample.encoding, msg_type)
                except codec.DecodeError as exc:
                    counter.rejected += 1
                    self.warn_once(key, str(exc))
                    continue
                try:
                    handler(msg, key)
                except ValueError as exc:  # bad input the handler refused: dropped, named once per key
                    counter.rejected += 1
                    self.warn_once(key, f"refused: {exc}")
                except Exception:
                    log.exception("handler for %s failed on one message; continuing", key)

        sub = self.session.declare_subscriber(key_expr, ch.put)
        self._entities.append(sub)
        self._subscriptions[id(ch)] = (sub, self._spawn(f"sub:{key_expr}", worker))
        return ch

    def unsubscribe(self, channel: _Channel[zenoh.Sample]) -> None:
        """Undo :meth:`subscribe` (given the channel it returned): undeclare the subscriber, so the
        router stops sending its samples here, and stop its worker once it has handled what it holds.
        The key's counter stays (a later ``subscribe`` on the same key counts on)."""
        with self._lock:
            got = self._subscriptions.pop(id(channel), None)
            if got is None:
                raise ValueError("unsubscribe: not a channel of a current subscription of this node")
            sub, thread = got
            self._entities.remove(sub)
            self._channels.remove(channel)
            self._threads.remove(thread)
        sub.undeclare()
        channel.close()
        if thread is not threading.current_thread():
            thread.join(timeout=5.0)

    def subscribe_raw(self, key_expr: str, handler: Callable[[zenoh.Sample], None]) -> Any:
        """Subscribe without decoding (recorder, dashboard bridges). The handler runs on Zenoh's
        thread and must only hand the sample over."""
        sub = self.session.declare_subscriber(self.key(key_expr), handler)
        self._entities.append(sub)
        return sub

    def queryable(
        self,
        key_expr: str,
        request_type: type[M],
        handler: Callable[[M, str], Message],
        *,
        capacity: int = 64,
        workers: int = 1,
    ) -> FifoChannel[zenoh.Query]:
        """Answer queries whose payload is ``request_type`` with the message ``handler`` returns.

        Queries wait in a FIFO; when it is full a query is answered with an error ("busy").
        A request that does not decode, or that the handler refuses by raising ``ValueError``, is answered
        with an error reply naming the problem, counted in the key's ``rejected`` and warned once per kind
        (as a subscriber's)."""
        key_expr = self.key(key_expr)
        ch: FifoChannel[zenoh.Query] = FifoChannel(capacity)
        counter = self._counter(key_expr, outgoing=False)
        counter.channel = ch
        self._channels.append(ch)

        def on_query(query: zenoh.Query) -> None:
            if not ch.put(query):
                query.reply_err(f"{key_expr}: busy ({capacity} queries waiting)")

        def worker() -> None:
            while True:
                try:
                    query = ch.get(0.5)
                except Closed:
                    return
                if query is None:
                    continue
                try:
                    self._answer(query, key_expr, request_type, handler, counter)
                finally:
                    query.drop()  # type: ignore[no-untyped-call]

        q = self.session.declare_queryable(key_expr, on_query)
        self._entities.append(q)
        for i in range(workers):
            self._spawn(f"queryable:{key_expr}:{i}", worker)
        return ch

    def _answer(
        self,
        query: zenoh.Query,
        key_expr: str,
        request_type: type[M],
        handler: Callable[[M, str], Message],
        counter: Counter,
    ) -> None:
        key = str(query.key_expr)
        payload = query.payload.to_bytes() if query.payload is not None else b""
        counter.add(len(payload))
        try:
            req = codec.decode(payload, query.encoding, request_type)
        except codec.DecodeError as exc:
            counter.rejected += 1
            self.warn_once(key, str(exc))
            query.reply_err(f"{key}: {exc}")
            return
        try:
            reply = handler(req, key)
        except ValueError as exc:  # a request the handler refused: told to the asker, counted, named once
            counter.rejected += 1
            self.warn_once(key, f"refused: {exc}")
            query.reply_err(f"{key}: {exc}")
            return
        except Exception as exc:
            log.exception("query handler for %s failed", key)
            query.reply_err(f"{key}: internal error: {exc}")
            return
        data, enc = codec.encode(reply)
        query.reply(key_expr if "*" not in key_expr else key, data, encoding=enc)

    def request(
        self,
        key: str,
        msg: Message,
        reply_type: type[R],
        *,
        timeout_s: float = 5.0,
    ) -> R:
        """Send a query and return the first decodable reply; raise :class:`RequestError` otherwise: the
        error replies, "nobody answers on <key>" at once when the query found no queryable (the reply
        stream ended before the timeout without a reply), or "no reply on <key> within N s" when one
        matched and did not answer in time."""
        key = self.key(key)
        data, enc = codec.encode(msg)
        t0 = time.monotonic()
        replies = self.session.get(key, payload=data, encoding=enc, timeout=timeout_s)
        errors: list[str] = []
        for reply in replies:
            if reply.ok is not None:
                sample = reply.ok
                try:
                    return codec.decode(sample.payload.to_bytes(), sample.encoding, reply_type)
                except codec.DecodeError as exc:
                    errors.append(str(exc))
            else:
                err = reply.err
                errors.append(err.payload.to_string() if err is not None else "error reply")
        if errors and any(e != "Timeout" for e in errors):
            raise RequestError("; ".join(errors))
        # zenoh ends the stream at once when no queryable matches; at the timeout (through a router: with
        # an error reply "Timeout") when one matched and did not answer
        if not errors and time.monotonic() - t0 < timeout_s - min(0.1, 0.1 * timeout_s):
            raise NobodyAnswers(f"nobody answers on {key}")
        raise RequestError(f"no reply on {key} within {timeout_s:g} s")

    def liveliness_token(self, key: str) -> Any:
        token = self.session.liveliness().declare_token(self.key(key))
        self._entities.append(token)
        return token

    def close(self) -> None:
        if self.closed.is_set():
            return
        self.closed.set()
        for ch in self._channels:
            ch.close()
        for ent in reversed(self._entities):
            try:
                ent.undeclare()
            except Exception as exc:  # already undeclared or session gone
                log.debug("undeclare failed: %s", exc)
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=1.0)
        if self._owns_session:
            self.session.close()  # type: ignore[no-untyped-call]

    def __enter__(self) -> Node:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
