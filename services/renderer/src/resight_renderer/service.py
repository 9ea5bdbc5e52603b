"""The renderer on the bus.

- queryable ``keys.RENDER_VIEW`` (RenderRequest → RenderResponse): one view per pose, from the
  service's copy of the map; a singular pose or absurd intrinsics → an error reply naming it.
- subscriber ``keys.MAP_STATS``: when ``map_version`` moves, the copy is refreshed by a whole-map
  ``keys.MAP_QUERY`` (with surfels) on the sync thread, at most once per ``sync_min_period_s``;
  requests keep being answered from the previous copy meanwhile.
"""

from __future__ import annotations

import logging
import threading
import time

from resight.bus import keys
from resight.bus.node import Node, RequestError
from resight.render import PointMap, render, warmup
from resight.render.wire import map_from_answer, parse_request, view_msg, whole_map_query
from resight.v1 import common_pb2, map_pb2, render_pb2

from resight_renderer.settings import RendererSettings

log = logging.getLogger(__name__)


class RendererService:
    def __init__(self, node: Node, settings: RendererSettings, pmap: PointMap | None = None) -> None:
        self.node = node
        self.settings = settings
        self._map = pmap if pmap is not None else PointMap()
        self._follow_store = pmap is None
        self._lock = threading.Lock()
        self._wanted_version = -1
        self._sync_needed = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def map(self) -> PointMap:
        with self._lock:
            return self._map

    def set_map(self, pmap: PointMap) -> None:
        """Replace the map (in-process use and tests); the swap is atomic for requests."""
        with self._lock:
            self._map = pmap

    def start(self) -> None:
        t0 = time.monotonic()
        warmup()
        log.info("render kernels ready in %.1f s", time.monotonic() - t0)
        self.node.queryable(keys.RENDER_VIEW, render_pb2.RenderRequest, self._on_request, workers=self.settings.workers)
        if self._follow_store:
            self.node.subscribe(keys.MAP_STATS, map_pb2.MapStats, self._on_stats)
            self._sync_needed.set()  # pull whatever the store has now
            self._thread = threading.Thread(target=self._sync_loop, name="renderer:sync", daemon=True)
            self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._sync_needed.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def _on_request(self, req: render_pb2.RenderRequest, _key: str) -> render_pb2.RenderResponse:
        poses, want = parse_request(req, self.settings.max_views)  # ValueError → error reply
        pmap = self.map
        far = req.max_depth_m if req.max_depth_m > 0 else self.settings.max_depth_m
        t0 = time.perf_counter()
        views = [
            render(pmap, T, req.intrinsics, want=want, max_depth_m=far, hole_fill=self.settings.hole_fill_px)
            for T in poses
        ]
        ms = (time.perf_counter() - t0) * 1e3
        return render_pb2.RenderResponse(
            header=common_pb2.Header(stamp_ns=time.time_ns(), frame_id="world"),
            views=[view_msg(v, want) for v in views],
            render_ms=ms,
            map_version=pmap.version,
        )

    def _on_stats(self, stats: map_pb2.MapStats, _key: str) -> None:
        if stats.map_version != self.map.version:
            self._wanted_version = int(stats.map_version)
            self._sync_needed.set()

    def _sync_loop(self) -> None:
        last = 0.0
        while not self._stop.is_set():
            self._sync_needed.wait()
            if self._stop.is_set():
                return
            wait = self.settings.sync_min_period_s - (time.monotonic() - last)
            if wait > 0 and self._stop.wait(wait):
                return
            self._sync_needed.clear()
            last = time.monotonic()
            try:
                ans = self.node.request(
                    keys.MAP_QUERY,
                    whole_map_query(),
                    map_pb2.MapAnswer,
                    timeout_s=self.settings.sync_timeout_s,
                )
                pmap = map_from_answer(ans)
            except RequestError as exc:
                log.debug("map sync: no map store answer (%s)", exc)
                continue
            except ValueError as exc:
                log.warning("map sync: unusable answer from the map store: %s", exc)
                continue
            self.set_map(pmap)
            log.debug("map synced: version %d, %d surfels", pmap.version, len(pmap))
