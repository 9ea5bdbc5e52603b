"""What the routes depend on: the app's state (:class:`Dash`), the operator behind a control (bearer
token), vehicle ids in paths, and the checks every route shares."""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import logging
import time
from collections import deque
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

from fastapi import Depends, FastAPI, Header, HTTPException, Request, Security, status
from fastapi import Path as PathParam
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from resight import paths
from resight.bus.node import Node
from resight.settings import BusSettings, EnvSettings

from resight_dashboard.bridge import Bridge
from resight_dashboard.hub import Hub
from resight_dashboard.recordings import RecorderError, Recordings
from resight_dashboard.schemas import ID_PATTERN, OPERATOR_PATTERN, AuditEntry
from resight_dashboard.settings import DashboardSettings, resolve_token

log = logging.getLogger(__name__)


@dataclass
class Dash:
    settings: DashboardSettings
    token: str
    hub: Hub
    recordings: Recordings
    bus_settings: BusSettings
    node: Node | None = None
    owns_node: bool = False
    bridge: Bridge | None = None
    audit: deque[AuditEntry] = field(default_factory=lambda: deque(maxlen=200))
    started_t: float = field(default_factory=time.monotonic)
    lifespans: int = 0

    def known(self, kind: str, vehicle_id: str) -> bool:
        if self.bridge is not None:
            return self.bridge.known(kind, vehicle_id)
        ids = self.settings.drones if kind == "drone" else self.settings.rovers
        return vehicle_id in ids

    def vehicles(self) -> dict[str, list[str]]:
        if self.bridge is not None:
            return self.bridge.vehicles()
        return {"drones": sorted(self.settings.drones), "rovers": sorted(self.settings.rovers)}

    def record(self, operator: str, peer: str, action: str, target: str, outcome: str) -> None:
        log.info("control %s %s by %s from %s: %s", action, target, operator, peer, outcome)
        self.audit.append(
            AuditEntry(
                stamp_ns=time.time_ns(),
                operator=operator,
                peer=peer,
                action=action,
                target=target,
                outcome=outcome,
            )
        )


def get_dash(request: Request) -> Dash:
    dash: Dash = request.app.state.dash
    return dash


def peer(request: Request) -> str:
    return f"{request.client.host}:{request.client.port}" if request.client else "?"


bearer = HTTPBearer(auto_error=False, description="the dashboard token (RESIGHT_DASHBOARD_TOKEN)")


def require_operator(
    request: Request,
    creds: Annotated[HTTPAuthorizationCredentials | None, Security(bearer)],
    x_operator: Annotated[str | None, Header(pattern=OPERATOR_PATTERN, description="who is acting (logged)")] = None,
) -> str:
    """The operator's name when the bearer token is right; 401 otherwise."""
    dash = get_dash(request)
    if creds is None or creds.scheme.lower() != "bearer":
        dash.record("?", peer(request), request.url.path, "-", "refused: no bearer token")
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED, "missing bearer token", headers={"WWW-Authenticate": "Bearer"}
        )
    if not hmac.compare_digest(creds.credentials.encode(), dash.token.encode()):
        dash.record(x_operator or "?", peer(request), request.url.path, "-", "refused: wrong token")
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "wrong bearer token", headers={"WWW-Authenticate": "Bearer"})
    return x_operator or "operator"


Operator = Annotated[str, Depends(require_operator)]
D = Annotated[Dash, Depends(get_dash)]
DroneId = Annotated[str, PathParam(pattern=ID_PATTERN, description="drone id, e.g. 0")]
RoverId = Annotated[str, PathParam(pattern=ID_PATTERN, description="rover id, e.g. 0")]


def need_vehicle(dash: Dash, kind: str, vehicle_id: str) -> None:
    if not dash.known(kind, vehicle_id):
        known = dash.vehicles()[f"{kind}s"]
        raise HTTPException(
            status.HTTP_404_NOT_FOUND, f"unknown {kind} {vehicle_id!r} (known: {', '.join(known) or 'none'})"
        )


def recorder_error(exc: RecorderError) -> HTTPException:
    return HTTPException(exc.status, str(exc))


def make_dash(
    settings: DashboardSettings,
    node: Node | None = None,
    *,
    env: EnvSettings | None = None,
    token: str | None = None,
    recordings_dir: Path | None = None,
) -> Dash:
    """The app's state (see :func:`resight_dashboard.app.create_app`); raises UnsafeSettings outside
    development with no token."""
    if token is None:
        token, generated = resolve_token(settings, env or EnvSettings())
        if generated:
            log.warning(
                "RESIGHT_DASHBOARD_TOKEN is not set (development): controls need the generated token %s",
                token,
            )
    bus_settings = node.settings if node is not None else BusSettings()
    rec_dir = recordings_dir or (paths.data_dir() / "recordings")
    dash = Dash(
        settings=settings,
        token=token,
        hub=Hub(None),
        recordings=Recordings(rec_dir, bus_settings, enabled=settings.recorder),
        bus_settings=bus_settings,
        node=node,
    )
    if node is not None:
        dash.bridge = Bridge(node, settings, dash.hub)
    return dash


@contextlib.asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    """Start the bus bridge (opening the session when the app has none), stop it at shutdown."""
    dash: Dash = app.state.dash
    # Re-entrant: test tools may run the lifespan of an app that is already running.
    dash.lifespans += 1
    if dash.lifespans > 1:
        try:
            yield
        finally:
            dash.lifespans -= 1
        return
    dash.hub.attach(asyncio.get_running_loop())
    if dash.node is None:
        dash.node = await asyncio.to_thread(Node, dash.bus_settings)
        dash.owns_node = True
        dash.bridge = Bridge(dash.node, dash.settings, dash.hub)
    assert dash.bridge is not None
    dash.bridge.start()
    try:
        yield
    finally:
        dash.lifespans -= 1
        await asyncio.to_thread(dash.bridge.close)
        await asyncio.to_thread(dash.recordings.close)
        if dash.owns_node and dash.node is not None:
            await asyncio.to_thread(dash.node.close)
