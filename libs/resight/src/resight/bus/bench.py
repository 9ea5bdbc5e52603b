"""``resight bench bus [--json] [--seconds S]``: the bus library against raw zenoh, same run.

A router and two client sessions on a free loopback port: the router and the subscribing session in
this process, the publishing session in a child process (as two services would be; in one process
the publisher's loop and the subscriber's worker fight over one GIL). Each path sends
640 × 480 × 3 frames at 30 Hz for latency (p50 / p99 from publish to the subscriber's handler) and
as fast as the publisher can for throughput (frames that reach the handler per second). The two
paths run in alternating rounds, so a change of machine load hits both alike; ``--seconds`` is the
time per path and phase, split over ``--rounds``.

- library: ``RgbdFrame`` (colour image) through ``Node.publisher(..., sensor=True).put`` and
  ``Node.subscribe`` (ring channel, worker thread, schema-checked decode);
- raw: ``bytes`` of the same size through ``session.put`` / ``declare_subscriber`` with the same
  congestion control and priority.

Prints one JSON object: ``{"library": {"p50_ms", "p99_ms", "max_fps", ...}, "raw": {...},
"overhead_ratio"}`` with overhead_ratio = library max_fps / raw max_fps.
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing as mp
import struct
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any

import numpy as np
import zenoh

from resight import logs
from resight.bus import keys
from resight.bus.channels import RingChannel
from resight.bus.node import Node
from resight.testing.bus import client_settings, open_router, unique_prefix
from resight.v1 import common_pb2, rover_pb2

log = logging.getLogger(__name__)

WIDTH, HEIGHT = 640, 480
_STAMP = struct.Struct("<q")


@dataclass
class Sink:
    """What a subscriber saw: latencies (ns) and a count, from the handler's thread."""

    latencies_ns: list[int] = field(default_factory=list)
    count: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, sent_ns: int) -> None:
        now = time.monotonic_ns()
        with self.lock:
            self.latencies_ns.append(now - sent_ns)
            self.count += 1

    def reset(self) -> None:
        with self.lock:
            self.latencies_ns.clear()
            self.count = 0


def _frame(color: bytes) -> rover_pb2.RgbdFrame:
    return rover_pb2.RgbdFrame(
        header=common_pb2.Header(frame_id="rover/bench/camera"),
        rover_id="bench",
        color=common_pb2.Image(width=WIDTH, height=HEIGHT, encoding="rgb8", step=WIDTH * 3, data=color),
    )


def _paced(send: Callable[[int], None], hz: float, seconds: float) -> int:
    period = 1.0 / hz
    n = int(seconds * hz)
    t0 = time.monotonic()
    for i in range(n):
        due = t0 + i * period
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        send(i)
    return n


def _flood(send: Callable[[int], None], seconds: float) -> tuple[int, float]:
    i = 0
    t0 = time.monotonic()
    end = t0 + seconds
    while time.monotonic() < end:
        send(i)
        i += 1
    return i, time.monotonic() - t0


def _settle(sink: Sink, before: int, timeout_s: float = 1.0) -> None:
    """Wait until the subscriber stops receiving (the tail of a flood)."""
    deadline = time.monotonic() + timeout_s
    last = -1
    while time.monotonic() < deadline:
        with sink.lock:
            c = sink.count
        if c == last and c >= before:
            return
        last = c
        time.sleep(0.05)


def _stats(lat_ns: list[int]) -> dict[str, float]:
    if not lat_ns:
        return {"p50_ms": float("nan"), "p99_ms": float("nan"), "max_ms": float("nan")}
    a = np.asarray(lat_ns, dtype=np.float64) / 1e6
    return {
        "p50_ms": round(float(np.percentile(a, 50)), 3),
        "p99_ms": round(float(np.percentile(a, 99)), 3),
        "max_ms": round(float(a.max()), 3),
    }


class _Publishers:
    """The publishing session, in a child process: both paths' publishers, driven over a pipe."""

    def __init__(self, endpoint: str, prefix: str, shared_memory: bool) -> None:
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_publisher_main, args=(child, endpoint, prefix, shared_memory), daemon=True)
        self._proc.start()
        ready = self._call(("ready",), timeout_s=30.0)
        if ready != "ok":
            raise RuntimeError(f"bench publisher failed: {ready}")

    def _call(self, cmd: tuple[Any, ...], timeout_s: float = 60.0) -> Any:
        self._conn.send(cmd)
        if not self._conn.poll(timeout_s):
            raise RuntimeError(f"bench publisher did not answer {cmd[0]!r} within {timeout_s:g} s")
        return self._conn.recv()

    def paced(self, path: str, seconds: float, hz: float) -> int:
        return int(self._call(("paced", path, seconds, hz)))

    def flood(self, path: str, seconds: float) -> tuple[int, float]:
        sent, took = self._call(("flood", path, seconds))
        return int(sent), float(took)

    def close(self) -> None:
        try:
            self._call(("quit",), timeout_s=5.0)
        except (RuntimeError, OSError, EOFError) as exc:
            log.debug("bench publisher quit: %s", exc)
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.kill()


def _publisher_main(conn: Connection, endpoint: str, prefix: str, shared_memory: bool) -> None:
    node = Node(client_settings(endpoint, prefix, shared_memory=shared_memory))
    try:
        rng = np.random.default_rng(0)
        color = rng.integers(0, 256, WIDTH * HEIGHT * 3, dtype=np.uint8).tobytes()
        msg = _frame(color)
        publisher = node.publisher(keys.rover_rgbd("bench"), rover_pb2.RgbdFrame, sensor=True)
        raw_pub = node.session.declare_publisher(
            node.key(keys.rover_rgbd("bench_raw")),
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.DATA,
        )
        payload = bytearray(len(msg.SerializeToString()))

        def lib_send(_i: int) -> None:
            msg.header.stamp_ns = time.monotonic_ns()
            publisher.put(msg)

        def raw_send(_i: int) -> None:
            _STAMP.pack_into(payload, 0, time.monotonic_ns())
            raw_pub.put(bytes(payload))

        sends = {"library": lib_send, "raw": raw_send}
        while True:
            cmd = conn.recv()
            if cmd[0] == "ready":
                _wait_match(publisher._pub)
                _wait_match(raw_pub)
                conn.send("ok")
            elif cmd[0] == "paced":
                conn.send(_paced(sends[cmd[1]], cmd[3], cmd[2]))
            elif cmd[0] == "flood":
                conn.send(_flood(sends[cmd[1]], cmd[2]))
            else:
                conn.send("bye")
                return
    finally:
        node.close()


def run_bench(seconds: float = 2.0, hz: float = 30.0, shared_memory: bool = False, rounds: int = 3) -> dict[str, Any]:
    """Both paths set up side by side, then measured in alternating rounds (so a change in machine
    load hits both alike); latency over all rounds, max_fps = median of the rounds."""
    frame_bytes = len(_frame(bytes(WIDTH * HEIGHT * 3)).SerializeToString())
    with open_router() as router:
        prefix = unique_prefix("bench")
        sub_node = Node(client_settings(router.endpoint, prefix, shared_memory=shared_memory))
        pubs: _Publishers | None = None
        try:
            # library: Node.subscribe (ring channel, worker thread, schema-checked decode)
            sinks = {"library": Sink(), "raw": Sink()}
            sub_node.subscribe(
                keys.rover_rgbd("bench"),
                rover_pb2.RgbdFrame,
                lambda m, k: sinks["library"].add(m.header.stamp_ns),
                channel=RingChannel(1),
            )

            # raw: the payload's first 8 bytes carry the send time
            def on_raw(sample: zenoh.Sample) -> None:
                data = sample.payload.to_bytes()
                sinks["raw"].add(_STAMP.unpack_from(data)[0])

            raw_sub = sub_node.session.declare_subscriber(sub_node.key(keys.rover_rgbd("bench_raw")), on_raw)
            pubs = _Publishers(router.endpoint, prefix, shared_memory)
            for name in sinks:  # warm-up
                pubs.paced(name, 0.3, hz)
            time.sleep(0.2)
            lat: dict[str, list[int]] = {"library": [], "raw": []}
            sent: dict[str, int] = {"library": 0, "raw": 0}
            fps: dict[str, list[float]] = {"library": [], "raw": []}
            offered: dict[str, list[float]] = {"library": [], "raw": []}
            for r in range(rounds):
                for name in ("library", "raw") if r % 2 == 0 else ("raw", "library"):
                    sink = sinks[name]
                    sink.reset()
                    sent[name] += pubs.paced(name, seconds / rounds, hz)
                    time.sleep(0.15)
                    with sink.lock:
                        lat[name] += sink.latencies_ns
            for r in range(rounds):
                for name in ("library", "raw") if r % 2 == 0 else ("raw", "library"):
                    sink = sinks[name]
                    sink.reset()
                    n, took = pubs.flood(name, seconds / rounds)
                    with sink.lock:
                        received = sink.count
                    _settle(sink, received)
                    fps[name].append(received / took)
                    offered[name].append(n / took)
            raw_sub.undeclare()  # type: ignore[no-untyped-call]
        finally:
            if pubs is not None:
                pubs.close()
            sub_node.close()
    result: dict[str, Any] = {}
    for name in ("library", "raw"):
        result[name] = {
            **_stats(lat[name]),
            "sent_30hz": sent[name],
            "received_30hz": len(lat[name]),
            "max_fps": round(float(np.median(fps[name])), 1),
            "max_fps_rounds": [round(f, 1) for f in fps[name]],
            "sent_fps": round(float(np.median(offered[name])), 1),
        }
    raw_fps = result["raw"]["max_fps"]
    ratio = result["library"]["max_fps"] / raw_fps if raw_fps else float("nan")
    return {
        **result,
        "overhead_ratio": round(ratio, 3),
        "frame_bytes": frame_bytes,
        "seconds_per_phase": seconds,
        "rounds": rounds,
        "rate_hz": hz,
        "shared_memory": shared_memory,
        "targets": {"overhead_ratio_min": 0.9, "p99_ms_max_at_30hz": 10.0},
    }


def _wait_match(pub: Any, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pub.matching_status.matching:
            return
        time.sleep(0.01)
    raise RuntimeError("bench: the subscriber never matched the publisher")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--seconds", type=float, default=2.0, help="seconds per phase (default 2)")
    parser.add_argument("--hz", type=float, default=30.0, help="rate of the latency phase (default 30)")
    parser.add_argument("--rounds", type=int, default=3, help="alternating library/raw rounds (default 3)")
    parser.add_argument("--shm", action="store_true", help="enable Zenoh shared memory (off by default)")


def run(args: argparse.Namespace) -> int:
    logs.configure(None, "WARNING")
    if args.seconds <= 0 or args.hz <= 0 or args.rounds < 1:
        sys.stderr.write("resight bench bus: --seconds and --hz must be > 0, --rounds >= 1\n")
        return 2
    result = run_bench(args.seconds, args.hz, args.shm, args.rounds)
    if args.json:
        sys.stdout.write(json.dumps(result) + "\n")
    else:
        for path in ("library", "raw"):
            r = result[path]
            sys.stdout.write(
                f"{path:<8} p50 {r['p50_ms']:.2f} ms  p99 {r['p99_ms']:.2f} ms  max {r['max_fps']:.0f} fps\n"
            )
        sys.stdout.write(f"overhead_ratio {result['overhead_ratio']:.3f} (library / raw max_fps)\n")
    return 0
