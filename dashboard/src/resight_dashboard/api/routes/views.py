"""Read-only views: the page, health, vehicles, the page's snapshot, services, readiness, the mission,
the browsers' queues, the audit."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse, HTMLResponse
from resight.bus import keys

from resight_dashboard.deps import D
from resight_dashboard.schemas import ERR, AuditEntry, ClientStats, Readiness, ServerHealth, Vehicles

router = APIRouter()
STATIC = Path(__file__).resolve().parents[2] / "static"


@router.get("/", response_class=HTMLResponse, summary="The operator page", include_in_schema=False)
async def index() -> FileResponse:
    return FileResponse(STATIC / "index.html", media_type="text/html")


@router.get("/healthz", response_model=ServerHealth, summary="Is the dashboard up and on the bus")
async def healthz(dash: D) -> ServerHealth:
    on_bus = dash.node is not None and not dash.node.closed.is_set()
    return ServerHealth(
        status="ok" if on_bus else "degraded",
        bus=on_bus,
        clients=dash.hub.n_clients,
        uptime_s=round(time.monotonic() - dash.started_t, 1),
    )


@router.get("/api/vehicles", response_model=Vehicles, summary="Drone and rover ids (settings + seen on the bus)")
async def vehicles(dash: D) -> Vehicles:
    return Vehicles(**dash.vehicles())


@router.get(
    "/api/state",
    summary="Snapshot of everything the page shows, as JSON (no images)",
    response_model=dict[str, Any],
)
async def state(dash: D) -> dict[str, Any]:
    b = dash.bridge
    return {
        "meta": b.meta() if b else {**dash.vehicles(), "panels": {}},
        "telemetry": b.telemetry() if b else {},
        "services": b.services() if b else [],
        "streams": b.streams() if b else [],
        "trajectories": b.trajectories() if b else {},
        "recording": dash.recordings.status(),
    }


@router.get(
    "/api/services",
    summary="Services from liveliness, with their message rates",
    response_model=list[dict[str, Any]],
)
async def services(dash: D) -> list[dict[str, Any]]:
    return dash.bridge.services() if dash.bridge else []


@router.get(
    "/api/ready",
    summary="Whether each drone's mission could start now, and what it still waits for",
    response_model=Readiness,
)
async def ready(dash: D) -> dict[str, Any]:
    return dash.bridge.readiness() if dash.bridge else {"drones": {}}


@router.get(
    "/api/mission",
    summary="The latest mission status",
    response_model=dict[str, Any],
    responses={404: {**ERR, "description": "no mission status seen yet"}},
)
async def mission(dash: D) -> dict[str, Any]:
    t = dash.bridge.telemetry().get("mission/status") if dash.bridge else None
    if t is None:
        raise HTTPException(404, f"no data on {keys.MISSION_STATUS} yet")
    return t


@router.get("/api/clients", response_model=list[ClientStats], summary="Per-browser stream queues")
async def clients(dash: D) -> list[ClientStats]:
    return [
        ClientStats(
            client_id=c.client_id,
            peer=c.peer,
            pending=c.pending,
            pending_bytes=c.pending_bytes,
            offered=c.offered,
            sent=c.sent,
            dropped=c.dropped,
        )
        for c in dash.hub.clients.values()
    ]


@router.get("/api/audit", response_model=list[AuditEntry], summary="The latest controls: who, what, outcome")
async def audit(dash: D) -> list[AuditEntry]:
    return list(dash.audit)
