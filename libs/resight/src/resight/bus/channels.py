"""Bounded hand-over channels from Zenoh's callback threads to a service's own thread.

A Zenoh callback that blocks stalls the whole session, so callbacks only ``put`` here (O(1),
never blocking) and a worker thread ``get``s.

- :class:`RingChannel` for sensor streams: when full, the oldest item is dropped.
- :class:`FifoChannel` for commands: when full, the new item is refused (``put`` returns False)
  so the caller can answer "busy" instead of losing a command silently.
"""

from __future__ import annotations

import collections
import threading
from typing import Generic, TypeVar

T = TypeVar("T")


class Closed(Exception):
    """The channel was closed while waiting."""


class _Channel(Generic[T]):
    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"channel capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self._items: collections.deque[T] = collections.deque()
        self._cond = threading.Condition()
        self._closed = False
        self.dropped = 0
        self.accepted = 0

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)

    def put(self, item: T) -> bool:
        raise NotImplementedError

    def get(self, timeout: float | None = None) -> T | None:
        """Next item, or None after ``timeout`` seconds; raises :class:`Closed` once closed and empty."""
        with self._cond:
            if not self._items and not self._closed:
                self._cond.wait(timeout)
            if self._items:
                return self._items.popleft()
            if self._closed:
                raise Closed()
            return None

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    @property
    def closed(self) -> bool:
        return self._closed


class RingChannel(_Channel[T]):
    def put(self, item: T) -> bool:
        with self._cond:
            if self._closed:
                return False
            if len(self._items) >= self.capacity:
                self._items.popleft()
                self.dropped += 1
            self._items.append(item)
            self.accepted += 1
            self._cond.notify()
            return True


class FifoChannel(_Channel[T]):
    def put(self, item: T) -> bool:
        with self._cond:
            if self._closed or len(self._items) >= self.capacity:
                self.dropped += 1
                return False
            self._items.append(item)
            self.accepted += 1
            self._cond.notify()
            return True
