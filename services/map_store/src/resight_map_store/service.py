"""The map store on the bus.

- queryable ``keys.MAP_KEYFRAME`` (MapKeyframe → KeyframeAck): validated, committed to SQLite
  (WAL, synchronous=FULL), then acknowledged; fused into the map afterwards on the integrator
  thread. Re-sending an id is acknowledged without storing it twice.
- subscriber ``keys.MAP_CORRECTION`` (PoseCorrection): rewrites the poses in one transaction and
  re-integrates the map from the stored keyframes with their corrected poses.
- queryable ``keys.MAP_QUERY`` (MapQuery → MapAnswer): visible points, region, stats.
- queryable ``keys.MAP_RESET`` (MapReset → MapResetAck): deletes every stored keyframe and empties the
  map (``map_version`` keeps counting up, so copies notice); stats are published at once. Ordered with
  the integrator: a keyframe acknowledged before the reset never comes back.
- publisher ``keys.MAP_STATS`` (MapStats): every ``stats_period_s`` and after each change.
On start the map is rebuilt from the database.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass

from resight.bus import keys
from resight.bus.channels import FifoChannel
from resight.bus.node import Node
from resight.render import PointMap
from resight.v1 import common_pb2, map_pb2

from resight_map_store.db import KeyframeDb
from resight_map_store.mapping import Decoded, MapBuilder
from resight_map_store.pipeline import MapStorePipeline
from resight_map_store.settings import MapStoreSettings

log = logging.getLogger(__name__)

_REBUILD = "rebuild"


@dataclass(frozen=True)
class _Queued:
    """A keyframe waiting for the integrator, from the map's ``generation`` (a reset starts a new one)."""

    generation: int
    decoded: Decoded


class MapStoreService:
    def __init__(self, node: Node, settings: MapStoreSettings) -> None:
        self.node = node
        self.settings = settings
        self.db = KeyframeDb(settings.db_path())
        self.builder = MapBuilder(settings.voxel_m, settings.max_depth_m, settings.drone_color_weight)
        # map versions keep counting up across this process's restarts too: the copies elsewhere (renderer,
        # tracker) compare them with the last reset's, and a restarted store must not look older than it
        self.builder.map = PointMap(voxel_m=settings.voxel_m, version=self.db.next_epoch() << 32)
        self.pipeline = MapStorePipeline(self.db, self.builder)
        self._map_lock = threading.RLock()
        # taken around "store a keyframe + queue it" and around a reset, so a reset falls between
        # two keyframes, never inside one
        self._ingest_lock = threading.Lock()
        self.generation = 0  # counts resets; read and moved under _map_lock
        self.resets = 0
        self._work: queue.Queue[object] = queue.Queue()
        self._stop = threading.Event()
        self._changed = threading.Event()
        self._threads: list[threading.Thread] = []

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> None:
        log.info("map store database %s holds %d keyframes", self.db.path, self.db.count())
        self._work.put(_REBUILD)
        self._stats_pub = self.node.publisher(keys.MAP_STATS, map_pb2.MapStats, sensor=False)
        self.node.queryable(keys.MAP_KEYFRAME, map_pb2.MapKeyframe, self._on_keyframe, capacity=256)
        self.node.queryable(keys.MAP_QUERY, map_pb2.MapQuery, self._on_query)
        self.node.queryable(keys.MAP_RESET, map_pb2.MapReset, self._on_reset, capacity=8)
        self.node.subscribe(keys.MAP_CORRECTION, map_pb2.PoseCorrection, self._on_correction, channel=FifoChannel(256))
        for name, fn in (("integrator", self._integrate_loop), ("stats", self._stats_loop)):
            t = threading.Thread(target=fn, name=f"map_store:{name}", daemon=True)
            t.start()
            self._threads.append(t)

    def close(self) -> None:
        self._stop.set()
        self._work.put(None)
        for t in self._threads:
            t.join(timeout=5.0)
        self.db.close()

    # -- handlers -------------------------------------------------------------------------------
    def _on_keyframe(self, kf: map_pb2.MapKeyframe, _key: str) -> map_pb2.KeyframeAck:
        with self._ingest_lock:
            # committed (fsynced) when this returns; the generation moves only under _ingest_lock, so
            # it is read here without waiting for the integrator's map lock
            ack, decoded = self.pipeline.keyframe(kf)
            if decoded is not None:
                self._work.put(_Queued(self.generation, decoded))
        ack.header.stamp_ns = time.time_ns()
        return ack

    def _on_reset(self, req: map_pb2.MapReset, _key: str) -> map_pb2.MapResetAck:
        """Forget everything: the database first (so a restart finds nothing), then the map. A keyframe
        still queued for the integrator belongs to the old generation and is dropped there."""
        with self._ingest_lock:
            n = self.db.clear()
            with self._map_lock:
                self.generation += 1
                self.resets += 1
                self.builder.reset()
                stats = self.builder.stats()
        why = req.reason or "no reason given"
        log.info("map reset (%s): %d keyframes deleted, map version %d", why, n, stats.map_version)
        try:
            self._stats_pub.put(stats)
        except Exception as exc:  # the session is closing
            log.debug("stats put failed: %s", exc)
        return map_pb2.MapResetAck(
            header=common_pb2.Header(stamp_ns=time.time_ns()),
            request_id=req.request_id,
            done=True,
            map_version=int(stats.map_version),
        )

    def _on_correction(self, msg: map_pb2.PoseCorrection, _key: str) -> None:
        if self.pipeline.correction(msg):
            self._work.put(_REBUILD)

    def _on_query(self, q: map_pb2.MapQuery, _key: str) -> map_pb2.MapAnswer:
        with self._map_lock:
            ans = self.builder.answer(q)
        ans.header.stamp_ns = time.time_ns()
        return ans

    # -- workers --------------------------------------------------------------------------------
    def _rebuild(self) -> None:
        t0 = time.monotonic()
        with self._map_lock:
            n = self.pipeline.rebuild()
        log.info(
            "map rebuilt from %d keyframes: %d surfels in %.1f s",
            n,
            len(self.builder.map),
            time.monotonic() - t0,
        )

    def _integrate_loop(self) -> None:
        while not self._stop.is_set():
            item = self._work.get()
            if item is None:
                return
            rebuild = item == _REBUILD
            # collapse a burst: one rebuild covers every queued keyframe
            pending = [item]
            while True:
                try:
                    nxt = self._work.get_nowait()
                except queue.Empty:
                    break
                if nxt is None:
                    self._stop.set()
                    break
                rebuild = rebuild or nxt == _REBUILD
                pending.append(nxt)
            if rebuild:
                self._rebuild()  # every keyframe in the database (a reset emptied it)
            else:
                with self._map_lock:
                    for q in pending:
                        assert isinstance(q, _Queued)
                        if q.generation == self.generation:  # else stored before a reset: gone
                            self.pipeline.add(q.decoded)
            self._changed.set()

    def stats(self) -> map_pb2.MapStats:
        with self._map_lock:
            return self.builder.stats()

    def health_counters(self) -> dict[str, float]:
        refused = self.pipeline.refused
        return {
            "map_store.resets": float(self.resets),
            "map_store.keyframes_refused": float(refused.get("keyframe refused", 0)),
            "map_store.corrections_ignored": float(refused.get("pose correction ignored", 0)),
        }

    def _stats_loop(self) -> None:
        while not self._stop.is_set():
            self._changed.wait(self.settings.stats_period_s)
            self._changed.clear()
            if self._stop.is_set():
                return
            try:
                self._stats_pub.put(self.stats())
            except Exception as exc:  # the session is closing
                log.debug("stats put failed: %s", exc)
