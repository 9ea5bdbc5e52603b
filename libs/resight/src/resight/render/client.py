"""Render through the renderer service, or in-process when no renderer answers.

::

    from resight.render.client import render_remote_or_local
    views = render_remote_or_local(node, local_map, [T1, T2], intr)   # list[View]
    views[0].source                                                    # "remote" or "local"

A refused request (bad pose, absurd intrinsics) raises ``ValueError`` with the service's
message; only "nobody answered" falls back to ``local_map`` (``None``: raise instead).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from resight.bus import keys
from resight.bus.node import NobodyAnswers, Node, RequestError
from resight.render.core import ALL, View, render
from resight.render.pointmap import PointMap
from resight.render.wire import render_request, view_from_msg
from resight.v1 import common_pb2, render_pb2

log = logging.getLogger(__name__)

F64 = npt.NDArray[np.float64]


class RendererUnavailable(RuntimeError):
    """No renderer service answered and no local map was given."""


def render_remote(
    node: Node,
    poses: Sequence[F64] | npt.NDArray[np.float64],
    intr: common_pb2.CameraIntrinsics,
    *,
    want: frozenset[str] | set[str] = ALL,
    timeout_s: float = 2.0,
) -> list[View]:
    """Views from the renderer service; RendererUnavailable when nobody answers, ValueError on refusal."""
    req = render_request(poses, intr, want=want)
    try:
        resp = node.request(keys.RENDER_VIEW, req, render_pb2.RenderResponse, timeout_s=timeout_s)
    except RequestError as exc:
        text = str(exc)
        if isinstance(exc, NobodyAnswers) or text.startswith("no reply") or text == "Timeout":  # nobody answered
            raise RendererUnavailable(text) from None
        raise ValueError(text) from None
    if resp.error:
        raise ValueError(resp.error)
    return [view_from_msg(v, intr, int(resp.map_version)) for v in resp.views]


def render_remote_or_local(
    node: Node | None,
    local_map: PointMap | None,
    poses: Sequence[F64] | npt.NDArray[np.float64],
    intr: common_pb2.CameraIntrinsics,
    *,
    want: frozenset[str] | set[str] = ALL,
    timeout_s: float = 2.0,
) -> list[View]:
    """Ask the renderer service; when none answers (or ``node`` is None) render ``local_map`` here."""
    if node is not None:
        try:
            return render_remote(node, poses, intr, want=want, timeout_s=timeout_s)
        except RendererUnavailable as exc:
            if local_map is None:
                raise
            log.debug("renderer service unavailable (%s); rendering in-process", exc)
    if local_map is None:
        raise RendererUnavailable("no node and no local map")
    return [render(local_map, np.asarray(T, np.float64), intr, want=want) for T in poses]
