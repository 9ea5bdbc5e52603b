"""The bridge's small pieces of state: trajectories, services seen, streams seen, rate gates."""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

import zenoh
from resight.bus.channels import RingChannel
from resight.v1 import (
    health_pb2,
)


@dataclass
class Trajectory:
    """Bounded x-y history of one vehicle; a point is kept when it moved ``spacing_m``."""

    maxlen: int
    spacing_m: float
    points: deque[tuple[float, float]] = field(init=False)

    def __post_init__(self) -> None:
        self.points = deque(maxlen=self.maxlen)

    def add(self, x: float, y: float) -> bool:
        if not (math.isfinite(x) and math.isfinite(y)):
            return False
        if self.points:
            px, py = self.points[-1]
            if math.hypot(x - px, y - py) < self.spacing_m:
                return False
        self.points.append((round(x, 3), round(y, 3)))
        return True


@dataclass
class StreamSeen:
    key: str
    count: int = 0
    last_t: float = 0.0


@dataclass
class ServiceRow:
    service: str
    instance: str
    alive: bool = False
    health: health_pb2.ServiceHealth | None = None
    health_t: float = 0.0
    alive_changed_t: float = field(default_factory=time.monotonic)


class RateGate:
    """At most ``hz`` passes per second per name, on average; the first one passes at once.

    Passes are due on a grid of ``1 / hz``; one up to a quarter period early still passes (so a 30 Hz
    stream with jitter gives 10 Hz through a 10 Hz gate, not 7.5), and after a gap the grid restarts.
    Not thread-safe: the caller serializes.
    """

    def __init__(self, hz: float, max_names: int = 256) -> None:
        self.period = 1.0 / hz
        self.max_names = max_names
        self._due: dict[str, float] = {}

    def ready(self, name: str, now: float) -> bool:
        due = self._due.get(name)
        if due is not None and now < due - 0.25 * self.period:
            return False
        if due is None and len(self._due) >= self.max_names:
            self._due.clear()  # bounded: a publisher inventing keys only resets the grid
        self._due[name] = due + self.period if due is not None and now - due < self.period else now + self.period
        return True


class GatedRing(RingChannel[zenoh.Sample]):
    """A ring channel that admits at most ``hz`` samples per second per key (on Zenoh's thread: a
    dict look-up), so the frames that would not be shown are never copied or decoded."""

    def __init__(self, capacity: int, hz: float) -> None:
        super().__init__(capacity)
        self._gate = RateGate(hz)
        self.skipped = 0

    def put(self, item: zenoh.Sample) -> bool:
        key, now = str(item.key_expr), time.monotonic()
        with self._cond:
            if not self._gate.ready(key, now):
                self.skipped += 1
                return False
        return super().put(item)
