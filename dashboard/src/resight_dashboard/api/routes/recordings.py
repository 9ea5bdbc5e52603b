"""Recordings: the MCAP files in the data folder, and starting / stopping ``resight record``."""

from __future__ import annotations

import asyncio
from typing import Annotated, Any

from fastapi import APIRouter, Request
from fastapi import Path as PathParam
from fastapi.responses import FileResponse

from resight_dashboard.deps import D, Operator, peer, recorder_error
from resight_dashboard.recordings import RecorderError
from resight_dashboard.schemas import (
    AUTH_RESPONSES,
    ERR,
    RecorderStatus,
    RecordingFile,
    RecordingList,
    RecordingResult,
    RecordStart,
)

router = APIRouter()


@router.get("/api/recordings", response_model=RecordingList, summary="Recordings in the data folder")
async def recordings(dash: D) -> RecordingList:
    st = await asyncio.to_thread(dash.recordings.status)
    files = await asyncio.to_thread(dash.recordings.list)
    return RecordingList(
        directory=str(dash.recordings.directory),
        status=RecorderStatus(**st),
        recordings=[RecordingFile(**f) for f in files],
    )


@router.get(
    "/api/recordings/{name}",
    summary="Download a recording (MCAP)",
    response_class=FileResponse,
    responses={200: {"content": {"application/octet-stream": {}}}, 404: ERR},
)
async def recording_file(dash: D, name: Annotated[str, PathParam(max_length=120)]) -> FileResponse:
    try:
        p = dash.recordings.path_of(name)
    except RecorderError as exc:
        raise recorder_error(exc) from None
    return FileResponse(p, media_type="application/octet-stream", filename=p.name)


rec_responses: dict[int | str, dict[str, Any]] = {
    **AUTH_RESPONSES,
    409: {**ERR, "description": "already recording / not recording"},
}


@router.post(
    "/api/recordings/start",
    response_model=RecordingResult,
    responses=rec_responses,
    summary="Start recording the bus into an MCAP file (resight record)",
)
async def recording_start(
    dash: D, request: Request, operator: Operator, body: RecordStart | None = None
) -> RecordingResult:
    body = body or RecordStart()
    try:
        res = await asyncio.to_thread(dash.recordings.start, body.name)
    except RecorderError as exc:
        dash.record(operator, peer(request), "recording.start", body.name or "-", f"{exc.status}: {exc}")
        raise recorder_error(exc) from None
    dash.record(operator, peer(request), "recording.start", str(res["name"]), "started")
    return RecordingResult(ok=True, operator=operator, result=res)


@router.post(
    "/api/recordings/stop",
    response_model=RecordingResult,
    responses=rec_responses,
    summary="Stop the current recording",
)
async def recording_stop(dash: D, request: Request, operator: Operator) -> RecordingResult:
    try:
        res = await asyncio.to_thread(dash.recordings.stop)
    except RecorderError as exc:
        dash.record(operator, peer(request), "recording.stop", "-", f"{exc.status}: {exc}")
        raise recorder_error(exc) from None
    dash.record(operator, peer(request), "recording.stop", str(res["name"]), f"stopped ({res['bytes']} bytes)")
    return RecordingResult(ok=True, operator=operator, result=res)
