"""The newest camera images as JPEG: the rover's colour and depth, the drone's video, the renderer's view."""

from __future__ import annotations

import asyncio
from typing import Any

from fastapi import APIRouter, HTTPException
from fastapi.responses import Response
from resight.bus import keys

from resight_dashboard.deps import D, Dash, DroneId, RoverId, need_vehicle
from resight_dashboard.schemas import ERR

router = APIRouter()


async def _image(dash: Dash, kind: str, vid: str, stream: str, key: str) -> Response:
    need_vehicle(dash, kind, vid)
    got = None
    if dash.bridge is not None:
        # Unwatched the cameras are not subscribed: this subscribes and waits for the next frame.
        got = await asyncio.to_thread(dash.bridge.fresh_image, f"{kind}/{vid}/{stream}", dash.settings.query_timeout_s)
    if got is None:
        raise HTTPException(404, f"no data on {dash.node.key(key) if dash.node else key} yet")
    head, jpeg = got
    return Response(
        jpeg,
        media_type="image/jpeg",
        headers={
            "Cache-Control": "no-store",
            "X-Seq": str(head.get("seq", "")),
            "X-Stamp-Ns": str(head.get("stamp_ns", "")),
        },
    )


img_responses: dict[int | str, dict[str, Any]] = {
    200: {"content": {"image/jpeg": {}}, "description": "the newest frame, JPEG"},
    404: {**ERR, "description": "unknown id, or no frame yet"},
}


@router.get(
    "/api/rovers/{rover_id}/color.jpg",
    summary="Newest rover colour image",
    responses=img_responses,
    response_class=Response,
)
async def rover_color(dash: D, rover_id: RoverId) -> Response:
    return await _image(dash, "rover", rover_id, "color", keys.rover_preview(rover_id))


@router.get(
    "/api/rovers/{rover_id}/depth.jpg",
    summary="Newest rover depth image, colourised",
    responses=img_responses,
    response_class=Response,
)
async def rover_depth(dash: D, rover_id: RoverId) -> Response:
    return await _image(dash, "rover", rover_id, "depth", keys.rover_preview(rover_id))


@router.get(
    "/api/drones/{drone_id}/video.jpg",
    summary="Newest drone video frame",
    responses=img_responses,
    response_class=Response,
)
async def drone_video(dash: D, drone_id: DroneId) -> Response:
    return await _image(dash, "drone", drone_id, "video", keys.drone_video(drone_id))


@router.get(
    "/api/drones/{drone_id}/render.jpg",
    summary="Renderer's view from the drone's tracked pose",
    responses=img_responses,
    response_class=Response,
)
async def drone_render(dash: D, drone_id: DroneId) -> Response:
    return await _image(dash, "drone", drone_id, "render", keys.RENDER_VIEW)
