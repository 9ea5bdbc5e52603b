"""Publish a recording back on the bus with its original timing (divided by ``rate``)."""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import zenoh
from resight.bus.node import Node

from resight_recorder.mcap_io import read_recording

log = logging.getLogger(__name__)


class Replayer:
    """``rate`` 1.0 = real time, 2.0 = twice as fast, 0 = as fast as possible."""

    def __init__(self, node: Node, path: str | Path, *, rate: float = 1.0, loop: bool = False) -> None:
        if rate < 0:
            raise ValueError(f"--rate: must be >= 0 (0 = as fast as possible), got {rate:g}")
        self.node, self.path, self.rate, self.loop = node, Path(path), rate, loop
        if not self.path.is_file():
            raise ValueError(f"replay: no such recording {str(self.path)!r}")
        self._pubs: dict[str, Any] = {}
        self._bad: set[str] = set()
        self.published: Counter[str] = Counter()
        self.passes = 0

    def _publisher(self, topic: str) -> Any:
        pub = self._pubs.get(topic)
        if pub is None:
            # One priority for every key so the original order across keys is kept on the wire.
            pub = self.node.session.declare_publisher(
                self.node.key(topic),
                congestion_control=zenoh.CongestionControl.BLOCK,
                priority=zenoh.Priority.DATA,
            )
            self._pubs[topic] = pub
        return pub

    def run(self, stop: threading.Event | None = None) -> dict[str, Any]:
        stop = stop or threading.Event()
        t_start = time.monotonic()
        span_ns = 0
        while not stop.is_set():
            span_ns = self._one_pass(stop)
            self.passes += 1
            if not self.loop:
                break
        for pub in self._pubs.values():
            pub.undeclare()
        self._pubs.clear()
        return {
            "file": str(self.path),
            "messages": sum(self.published.values()),
            "topics": dict(sorted(self.published.items())),
            "duration_s": round(span_ns / 1e9, 6),
            "wall_s": round(time.monotonic() - t_start, 3),
            "rate": self.rate,
            "passes": self.passes,
        }

    def _one_pass(self, stop: threading.Event) -> int:
        t0_wall = time.monotonic()
        first_ns: int | None = None
        last_ns = 0
        for rec in read_recording(self.path):
            if stop.is_set():
                break
            if first_ns is None:
                first_ns = rec.log_time_ns
            last_ns = rec.log_time_ns
            if self.rate > 0:
                due = t0_wall + (rec.log_time_ns - first_ns) / 1e9 / self.rate
                delay = due - time.monotonic()
                if delay > 0 and stop.wait(delay):
                    break
            if rec.topic in self._bad:
                continue
            try:
                self._publisher(rec.topic).put(rec.data, encoding=zenoh.Encoding(rec.encoding))
            except zenoh.ZError as exc:
                self._bad.add(rec.topic)
                log.warning("cannot replay topic %r: %s; skipping its messages", rec.topic, exc)
                continue
            self.published[rec.topic] += 1
        return last_ns - first_ns if first_ns is not None else 0
