"""The renderer on the bus.

- queryable ``keys.RENDER_VIEW`` (RenderRequest → RenderResponse): one view per pose, from the
  service's copy of the map; a singular pose or absurd intrinsics → an error reply naming it.
- subscriber ``keys.MAP_STATS``: when ``map_version`` moves, the copy is refreshed by a whole-map
  ``keys.MAP_QUERY`` (with surfels) on the sync thread, at most once per ``sync_min_period_s``;
  requests keep being answered from the previous copy meanwhile (:class:`resight.render.follow.MapFollower`).
"""

from __future__ import annotations

import logging
import time

from resight.bus import keys
from resight.bus.node import Node
from resight.render import PointMap, render, warmup
from resight.render.follow import MapFollower
from resight.render.wire import parse_request, view_msg
from resight.v1 import common_pb2, render_pb2

from resight_renderer.settings import RendererSettings

log = logging.getLogger(__name__)


class RendererService:
    def __init__(self, node: Node, settings: RendererSettings, pmap: PointMap | None = None) -> None:
        self.node = node
        self.settings = settings
        self._follower = MapFollower(
            node, min_period_s=settings.sync_min_period_s, timeout_s=settings.sync_timeout_s, name="renderer"
        )
        self._follow_store = pmap is None
        if pmap is not None:
            self._follower.set_map(pmap)

    @property
    def map(self) -> PointMap:
        return self._follower.map

    def set_map(self, pmap: PointMap) -> None:
        """Replace the map (in-process use and tests); the swap is atomic for requests."""
        self._follower.set_map(pmap)

    def start(self) -> None:
        t0 = time.monotonic()
        warmup()
        log.info("render kernels ready in %.1f s", time.monotonic() - t0)
        self.node.queryable(keys.RENDER_VIEW, render_pb2.RenderRequest, self._on_request, workers=self.settings.workers)
        if self._follow_store:
            self._follower.start()

    def close(self) -> None:
        self._follower.close()

    def _on_request(self, req: render_pb2.RenderRequest, _key: str) -> render_pb2.RenderResponse:
        poses, want = parse_request(req, self.settings.max_views)  # ValueError → error reply
        pixels = len(poses) * req.intrinsics.width * req.intrinsics.height
        if pixels > self.settings.max_pixels:  # refused before anything is allocated
            raise ValueError(
                f"{len(poses)} views of {req.intrinsics.width}x{req.intrinsics.height} are {pixels} pixels "
                f"(at most {self.settings.max_pixels}, RESIGHT_RENDERER_MAX_PIXELS)"
            )
        pmap = self.map
        far = req.max_depth_m if req.max_depth_m > 0 else self.settings.max_depth_m
        t0 = time.perf_counter()
        views = [
            render(
                pmap,
                T,
                req.intrinsics,
                want=want,
                max_depth_m=far,
                hole_fill=self.settings.hole_fill_px,
                threads=self.settings.threads,
            )
            for T in poses
        ]
        ms = (time.perf_counter() - t0) * 1e3
        return render_pb2.RenderResponse(
            header=common_pb2.Header(stamp_ns=time.time_ns(), frame_id="world"),
            views=[view_msg(v, want) for v in views],
            render_ms=ms,
            map_version=pmap.version,
        )
