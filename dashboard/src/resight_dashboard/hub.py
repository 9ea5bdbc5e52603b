"""Zenoh-thread → asyncio hand-over and per-client latest-value slots.

Bus callbacks run on Zenoh's (or a worker's) threads; the page is served by asyncio. ``Hub.post``
may be called from any thread: it overwrites a pending slot per topic and schedules one drain on
the loop with ``loop.call_soon_threadsafe``, so even a stalled loop holds at most one pending item
per topic. Each connected browser has a :class:`ClientSlots`: again one slot per topic, newest wins,
so a slow browser drops frames and a client that never reads never grows the server's memory.
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Item:
    """One message for the page: ``text`` (JSON) or ``data`` (binary frame)."""

    topic: str
    text: str | None = None
    data: bytes | None = None

    @property
    def size(self) -> int:
        return len(self.data) if self.data is not None else len(self.text or "")


@dataclass
class ClientSlots:
    """Latest item per topic for one client; ``get_batch`` waits for and takes everything pending."""

    client_id: int
    peer: str
    max_topics: int
    slots: OrderedDict[str, Item] = field(default_factory=OrderedDict)
    event: asyncio.Event = field(default_factory=asyncio.Event)
    offered: int = 0
    sent: int = 0
    dropped: int = 0
    refused_topics: int = 0

    def offer(self, item: Item) -> None:
        self.offered += 1
        if item.topic in self.slots:
            self.dropped += 1
            del self.slots[item.topic]
        elif len(self.slots) >= self.max_topics:
            self.refused_topics += 1
            return
        self.slots[item.topic] = item
        self.event.set()

    async def get_batch(self) -> list[Item]:
        await self.event.wait()
        self.event.clear()
        items = list(self.slots.values())
        self.slots.clear()
        return items

    @property
    def pending(self) -> int:
        return len(self.slots)

    @property
    def pending_bytes(self) -> int:
        return sum(i.size for i in self.slots.values())


class Hub:
    """Fan-out of the newest item per topic to every client; remembers the newest for late joiners."""

    def __init__(self, loop: asyncio.AbstractEventLoop | None, max_topics: int = 512) -> None:
        self.loop = loop
        self.max_topics = max_topics
        self.latest: OrderedDict[str, Item] = OrderedDict()
        self.clients: dict[int, ClientSlots] = {}
        self._ids = itertools.count(1)
        self._lock = threading.Lock()
        self._pending: dict[str, Item] = {}
        self._scheduled = False
        self.coalesced = 0
        self._n_clients = 0  # read from other threads without the loop
        self._listeners: list[Callable[[int], None]] = []

    def attach(self, loop: asyncio.AbstractEventLoop) -> None:
        """Deliver to ``loop`` from now on (the server's loop, known only once it runs)."""
        self.loop = loop

    # -- any thread ---------------------------------------------------------------------------
    def post(self, item: Item) -> None:
        """Hand an item to the loop (thread-safe, never blocks, bounded)."""
        loop = self.loop
        if loop is None:
            return
        with self._lock:
            if item.topic in self._pending:
                self.coalesced += 1
            self._pending[item.topic] = item
            if self._scheduled:
                return
            self._scheduled = True
        try:
            loop.call_soon_threadsafe(self._drain)
        except RuntimeError:  # the loop is closed: the server is shutting down
            with self._lock:
                self._pending.clear()
                self._scheduled = False

    @property
    def n_clients(self) -> int:
        return self._n_clients

    def on_clients(self, listener: Callable[[int], None]) -> None:
        """Call ``listener(n_clients)`` (on the loop thread; it must not block) after each connect and
        disconnect."""
        self._listeners.append(listener)

    # -- loop thread --------------------------------------------------------------------------
    def _drain(self) -> None:
        with self._lock:
            pending, self._pending = self._pending, {}
            self._scheduled = False
        for item in pending.values():
            self.publish(item)

    def publish(self, item: Item) -> None:
        if item.topic not in self.latest and len(self.latest) >= self.max_topics:
            log.warning("dashboard: topic limit %d reached, ignoring %s", self.max_topics, item.topic)
            return
        self.latest[item.topic] = item
        for c in self.clients.values():
            c.offer(item)

    def connect(self, peer: str) -> ClientSlots:
        c = ClientSlots(next(self._ids), peer, self.max_topics)
        for item in self.latest.values():
            c.offer(item)
        self.clients[c.client_id] = c
        self._clients_changed()
        return c

    def disconnect(self, c: ClientSlots) -> None:
        self.clients.pop(c.client_id, None)
        self._clients_changed()

    def _clients_changed(self) -> None:
        self._n_clients = len(self.clients)
        for listener in self._listeners:
            listener(self._n_clients)
