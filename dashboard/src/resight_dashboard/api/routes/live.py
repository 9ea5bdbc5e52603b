"""The live stream to the page: one WebSocket, ``/ws`` (its topics: ``static/js/topics.js``)."""

from __future__ import annotations

import asyncio
import contextlib
import logging

from fastapi import APIRouter, WebSocket
from starlette.websockets import WebSocketDisconnect

from resight_dashboard.hub import ClientSlots

log = logging.getLogger(__name__)
router = APIRouter()


@router.websocket("/ws")
async def ws(websocket: WebSocket) -> None:
    """Telemetry as JSON text messages, images and the map as binary frames (newest only)."""
    dash = websocket.app.state.dash
    await websocket.accept()
    peer = f"{websocket.client.host}:{websocket.client.port}" if websocket.client else "?"
    client = dash.hub.connect(peer)
    sender = asyncio.create_task(_send_loop(websocket, client))
    try:
        while True:
            msg = await websocket.receive()
            if msg["type"] == "websocket.disconnect":
                break
    except (WebSocketDisconnect, RuntimeError) as exc:
        log.debug("websocket %s closed: %r", peer, exc)
    finally:
        sender.cancel()
        with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, RuntimeError, OSError):
            await sender
        dash.hub.disconnect(client)


async def _send_loop(websocket: WebSocket, client: ClientSlots) -> None:
    while True:
        for item in await client.get_batch():
            if item.data is not None:
                await websocket.send_bytes(item.data)
            else:
                await websocket.send_text(item.text or "")
            client.sent += 1
