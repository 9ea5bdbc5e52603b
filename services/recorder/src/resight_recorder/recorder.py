"""Bus side of recording: raw subscriptions → a bounded FIFO → one writer thread → MCAP.

Zenoh's callback only hands the sample over (never blocks); the writer thread copies the payload,
strips the test key prefix and writes. If the writer falls behind by more than ``queue`` samples,
new samples are dropped and counted (one ERROR: data lost) rather than stalling the session.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import zenoh
from resight.bus import keys
from resight.bus.channels import Closed, FifoChannel
from resight.bus.node import Node

from resight_recorder.mcap_io import McapRecording

log = logging.getLogger(__name__)

HEALTH_ROOT = keys.HEALTH_ALL.removesuffix("**")


class Recorder:
    def __init__(
        self,
        node: Node,
        output: str | Path,
        key_exprs: Sequence[str] = (keys.ALL,),
        *,
        queue: int = 4096,
        compression: str = "lz4",
        with_health: bool = False,
        foxglove_companions: bool = True,
    ) -> None:
        self.node = node
        self.output = Path(output)
        self.key_exprs = list(key_exprs) or [keys.ALL]
        self.with_health = with_health
        self.recording = McapRecording(self.output, compression=compression, foxglove_companions=foxglove_companions)
        self._ch: FifoChannel[tuple[zenoh.Sample, int]] = FifoChannel(queue)
        self._subs: list[Any] = []
        self._prefix = node.settings.key_prefix
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._lost_logged = False
        self.skipped = 0
        self._stopped = False

    @property
    def dropped(self) -> int:
        return self._ch.dropped

    def start(self) -> None:
        self._thread.start()
        for expr in self.key_exprs:
            self._subs.append(self.node.subscribe_raw(expr, self._on_sample))
        log.info("recording %s into %s", ", ".join(self.key_exprs), self.output)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if not self._ch.put((sample, time.time_ns())) and not self._lost_logged:
            self._lost_logged = True
            log.error(
                "recorder queue full (%d samples): dropping samples; the recording is incomplete",
                self._ch.capacity,
            )

    def _run(self) -> None:
        while True:
            try:
                item = self._ch.get(0.5)
            except Closed:
                return
            if item is None:
                continue
            sample, t_ns = item
            if sample.kind != zenoh.SampleKind.PUT:
                continue
            key = keys.without_prefix(self._prefix, str(sample.key_expr))
            if not self.with_health and key.startswith(HEALTH_ROOT):
                self.skipped += 1
                continue
            self.recording.write(key, sample.payload.to_bytes(), str(sample.encoding), t_ns)

    def stop(self) -> dict[str, Any]:
        """Stop listening, write what is queued, finish the file; returns the summary."""
        if not self._stopped:
            self._stopped = True
            for sub in self._subs:
                sub.undeclare()
            self._subs.clear()
            self._ch.close()
            self._thread.join()
            self.recording.finish()
        return self.summary()

    def summary(self) -> dict[str, Any]:
        out = {"file": str(self.output), **self.recording.summary(), "dropped": self.dropped}
        return out
