"""A copy of the map store's reconstruction, kept current over the bus.

::

    follower = MapFollower(node, min_period_s=1.0)
    follower.start()          # subscribes to map stats, pulls the whole map when its version moves
    pmap = follower.map       # the last complete copy (an empty PointMap until the first pull)

The renderer service renders from such a copy; the tracker keeps one to render locally when the
renderer service misses a deadline. A pull happens on its own thread, at most once per
``min_period_s``; readers keep the previous copy meanwhile (the swap is atomic).
"""

from __future__ import annotations

import logging
import threading
import time

from resight.bus import keys
from resight.bus.node import Node, RequestError
from resight.render.pointmap import PointMap
from resight.render.wire import map_from_answer, whole_map_query
from resight.v1 import map_pb2

log = logging.getLogger(__name__)


class MapFollower:
    def __init__(self, node: Node, *, min_period_s: float = 1.0, timeout_s: float = 10.0, name: str = "map") -> None:
        self.node, self.min_period_s, self.timeout_s, self.name = node, min_period_s, timeout_s, name
        self._map = PointMap()
        self._lock = threading.Lock()
        self._sync_needed = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.pulls = 0
        # the map_version of the last empty map the store announced (a reset): a copy older than that
        # shows a world that is gone (after a simulator reset, another room)
        self.reset_version = -1

    @property
    def map(self) -> PointMap:
        with self._lock:
            return self._map

    def current(self, version: int) -> bool:
        """Whether a map of ``version`` is of the world the store holds now (not older than its last reset)."""
        return version >= self.reset_version

    def set_map(self, pmap: PointMap) -> None:
        with self._lock:
            self._map = pmap

    def pulled(self, pmap: PointMap) -> None:
        """The store's whole map as its query answered it: the copy from now on. No reset lies beyond the
        store's own version: a reset announced later than that was none (a garbage MapStats, points 0 at
        version 2^64-1, had made every copy stale for good), forgotten here."""
        self.reset_version = min(self.reset_version, pmap.version)
        self.set_map(pmap)
        self.pulls += 1

    def start(self) -> None:
        self.node.subscribe(keys.MAP_STATS, map_pb2.MapStats, self._on_stats)
        self._sync_needed.set()  # pull whatever the store has now
        self._thread = threading.Thread(target=self._loop, name=f"{self.name}:sync", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._sync_needed.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def _on_stats(self, stats: map_pb2.MapStats, _key: str) -> None:
        if stats.points == 0:
            self.reset_version = max(self.reset_version, int(stats.map_version))
        if stats.map_version != self.map.version:
            self._sync_needed.set()

    def _loop(self) -> None:
        last = -float("inf")
        while not self._stop.is_set():
            self._sync_needed.wait()
            if self._stop.is_set():
                return
            wait = self.min_period_s - (time.monotonic() - last)
            if wait > 0 and self._stop.wait(wait):
                return
            self._sync_needed.clear()
            last = time.monotonic()
            try:
                ans = self.node.request(keys.MAP_QUERY, whole_map_query(), map_pb2.MapAnswer, timeout_s=self.timeout_s)
                pmap = map_from_answer(ans)
            except RequestError as exc:
                log.debug("%s sync: no map store answer (%s)", self.name, exc)
                continue
            except ValueError as exc:
                log.warning("%s sync: unusable answer from the map store: %s", self.name, exc)
                continue
            self.pulled(pmap)
            log.debug("%s synced: version %d, %d surfels", self.name, pmap.version, len(pmap))
