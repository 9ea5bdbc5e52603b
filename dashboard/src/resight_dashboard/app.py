"""The dashboard's FastAPI app: a live page, read-only views, and guarded controls.

Build it with :func:`create_app` (settings are never built at import). Views need no token;
every control needs ``Authorization: Bearer <token>`` and is logged with who and what.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import logging
import time
import uuid
from collections import deque
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import Depends, FastAPI, Header, HTTPException, Request, Security, WebSocket, status
from fastapi import Path as PathParam
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from fastapi.staticfiles import StaticFiles
from google.protobuf.message import Message
from pydantic import BaseModel, ConfigDict, Field
from resight import paths, readiness
from resight.bus import keys
from resight.bus.node import NobodyAnswers, Node, RequestError
from resight.settings import BusSettings, EnvSettings
from resight.v1 import common_pb2, drone_pb2, mission_pb2, rover_pb2
from starlette.websockets import WebSocketDisconnect

from resight_dashboard.bridge import Bridge, to_dict
from resight_dashboard.hub import ClientSlots, Hub
from resight_dashboard.recordings import RecorderError, Recordings
from resight_dashboard.settings import DashboardSettings, resolve_token

log = logging.getLogger(__name__)

STATIC = Path(__file__).parent / "static"
ID_PATTERN = r"^[A-Za-z0-9_.-]{1,64}$"
OPERATOR_PATTERN = r"^[A-Za-z0-9_.@ -]{1,64}$"

# --- models --------------------------------------------------------------------------------


class ErrorBody(BaseModel):
    detail: str = Field(description="what went wrong")


class Vehicles(BaseModel):
    drones: list[str]
    rovers: list[str]


class ControlResult(BaseModel):
    """The outcome of a control: ``ok`` when the service accepted it."""

    ok: bool
    action: str
    target: str
    operator: str
    request_id: str
    detail: str = Field(description="the service's reason when it refused, else a short summary")
    ack: dict[str, Any] = Field(description="the service's acknowledgement message, as JSON")
    duration_s: float


class MissionStart(BaseModel):
    model_config = ConfigDict(extra="forbid")
    drone_ids: list[Annotated[str, Field(pattern=ID_PATTERN)]] = Field(
        default_factory=list,
        max_length=16,
        description="drones to fly; empty = every drone the mission knows",
    )
    rover_id: Annotated[str, Field(pattern=ID_PATTERN)] | None = Field(default=None, description="the rover")
    wait_ready_s: float = Field(
        default=0.0,
        ge=0.0,
        le=300.0,
        description="while the mission refuses because the stack is not ready yet (no map yet, no drone video "
        "frame yet, no fresh drone state), ask again for up to this long, s; 0 = answer at once",
    )


class DroneReadiness(BaseModel):
    ready: bool
    waiting_for: list[str] = Field(description="what the drone's mission still waits for; empty when ready")
    summary: str


class Readiness(BaseModel):
    drones: dict[str, DroneReadiness]


class MissionAbort(BaseModel):
    model_config = ConfigDict(extra="forbid")
    mode: Literal["land", "hover"] = Field(default="land", description="land at once, or stop and hover")
    drone_ids: list[Annotated[str, Field(pattern=ID_PATTERN)]] = Field(
        default_factory=list, max_length=16, description="drones to abort; empty = every drone the mission flies"
    )


class MissionPark(BaseModel):
    model_config = ConfigDict(extra="forbid")
    drone_id: Annotated[str, Field(pattern=ID_PATTERN)] = Field(description="the drone on the deck")


class Drive(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    linear_mps: float = Field(ge=-5.0, le=5.0, description="forward speed, m/s (limited by settings)")
    angular_radps: float = Field(
        default=0.0, ge=-10.0, le=10.0, description="turn rate, rad/s, counter-clockwise seen from above"
    )
    duration_s: float = Field(default=1.0, ge=0.0, le=10.0, description="how long; 0 = until the next command")


class RecordStart(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str | None = Field(
        default=None, pattern=r"^[A-Za-z0-9_.-]{1,80}$", description="file stem; default rec-YYYYmmdd-HHMMSS"
    )


class RecordingFile(BaseModel):
    name: str
    bytes: int
    modified_ns: int
    recording: bool


class RecorderStatus(BaseModel):
    enabled: bool
    installed: bool
    recording: bool
    name: str | None
    elapsed_s: float | None
    bytes: int


class RecordingList(BaseModel):
    directory: str
    status: RecorderStatus
    recordings: list[RecordingFile]


class RecordingResult(BaseModel):
    ok: bool
    operator: str
    result: dict[str, Any]


class ClientStats(BaseModel):
    client_id: int
    peer: str
    pending: int = Field(description="items waiting in this client's slots (at most one per topic)")
    pending_bytes: int
    offered: int
    sent: int
    dropped: int = Field(description="items replaced by a newer one before the client took them")


class AuditEntry(BaseModel):
    stamp_ns: int
    operator: str
    peer: str
    action: str
    target: str
    outcome: str


class ServerHealth(BaseModel):
    status: Literal["ok", "degraded"]
    bus: bool
    clients: int
    uptime_s: float


ERR = {"model": ErrorBody}
AUTH_RESPONSES: dict[int | str, dict[str, Any]] = {
    401: {**ERR, "description": "no or wrong bearer token"},
    503: {**ERR, "description": "the service behind the control is not there or refused to answer"},
    504: {**ERR, "description": "the service did not answer in time"},
}

# --- state ---------------------------------------------------------------------------------


@dataclass
class Dash:
    settings: DashboardSettings
    token: str
    hub: Hub
    recordings: Recordings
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


def _peer(request: Request) -> str:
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
        dash.record("?", _peer(request), request.url.path, "-", "refused: no bearer token")
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED, "missing bearer token", headers={"WWW-Authenticate": "Bearer"}
        )
    if not hmac.compare_digest(creds.credentials.encode(), dash.token.encode()):
        dash.record(x_operator or "?", _peer(request), request.url.path, "-", "refused: wrong token")
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "wrong bearer token", headers={"WWW-Authenticate": "Bearer"})
    return x_operator or "operator"


Operator = Annotated[str, Depends(require_operator)]
D = Annotated[Dash, Depends(get_dash)]
DroneId = Annotated[str, PathParam(pattern=ID_PATTERN, description="drone id, e.g. 0")]
RoverId = Annotated[str, PathParam(pattern=ID_PATTERN, description="rover id, e.g. 0")]


def _need_vehicle(dash: Dash, kind: str, vehicle_id: str) -> None:
    if not dash.known(kind, vehicle_id):
        known = dash.vehicles()[f"{kind}s"]
        raise HTTPException(
            status.HTTP_404_NOT_FOUND, f"unknown {kind} {vehicle_id!r} (known: {', '.join(known) or 'none'})"
        )


def _header() -> common_pb2.Header:
    return common_pb2.Header(stamp_ns=time.time_ns(), frame_id="dashboard")


async def _control(
    dash: Dash,
    request: Request,
    operator: str,
    action: str,
    target: str,
    key: str,
    msg: Message,
    reply_type: type[Message],
    timeout_s: float,
    verdict: Callable[[Any], tuple[bool, str]],
    request_id: str,
    wait_ready_s: float = 0.0,
) -> JSONResponse:
    """Send a command query and answer with its verdict. ``wait_ready_s``: a refusal naming an input the
    stack is still waiting for (:data:`resight.readiness.NOT_READY`) is asked again once a second that long."""
    peer = _peer(request)
    if dash.node is None:
        dash.record(operator, peer, action, target, "503: not connected to the bus")
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the dashboard is not connected to the bus")
    bus_key = dash.node.key(key)
    t0 = time.monotonic()
    try:
        while True:
            ack = await asyncio.to_thread(dash.node.request, key, msg, reply_type, timeout_s=timeout_s)
            ok, detail = verdict(ack)
            if ok or not readiness.not_ready(detail) or time.monotonic() - t0 + 1.0 > wait_ready_s:
                break
            await asyncio.sleep(1.0)
            header = getattr(msg, "header", None)
            if header is not None:
                header.stamp_ns = time.time_ns()
    except RequestError as exc:
        elapsed = time.monotonic() - t0
        text = str(exc)
        timed_out = elapsed >= 0.9 * timeout_s or text.split(";")[0].strip() == "Timeout"
        if timed_out:
            code, detail = 504, f"no reply on {bus_key} within {timeout_s:g} s"
        elif isinstance(exc, NobodyAnswers) or text.startswith("no reply"):
            code, detail = 503, f"no service answers on {bus_key} (is it running?)"
        else:
            code, detail = 503, f"the service on {bus_key} answered with an error: {text}"
        dash.record(operator, peer, action, target, f"{code}: {detail}")
        raise HTTPException(code, detail) from None
    if not ok and wait_ready_s > 0 and readiness.not_ready(detail):
        detail = f"{detail} (still, after waiting {time.monotonic() - t0:.0f} s)"
    result = ControlResult(
        ok=ok,
        action=action,
        target=target,
        operator=operator,
        request_id=request_id,
        detail=detail,
        ack=to_dict(ack),
        duration_s=round(time.monotonic() - t0, 3),
    )
    dash.record(operator, peer, action, target, f"{'accepted' if ok else 'refused'}: {detail}")
    return JSONResponse(result.model_dump(), status_code=200 if ok else 409)


def _mission_verdict(ack: mission_pb2.MissionCommandAck) -> tuple[bool, str]:
    return ack.accepted, ack.error or f"accepted (mission {ack.mission_id or '?'})"


def _drone_verdict(ack: drone_pb2.DroneCommandAck) -> tuple[bool, str]:
    ok = ack.outcome == drone_pb2.DroneCommandAck.OUTCOME_OK
    name = drone_pb2.DroneCommandAck.Outcome.Name(ack.outcome)
    return ok, ack.error or name


def _rover_verdict(ack: rover_pb2.RoverCommandAck) -> tuple[bool, str]:
    return ack.accepted, ack.error or "accepted"


CONTROL_RESPONSES: dict[int | str, dict[str, Any]] = {
    **AUTH_RESPONSES,
    404: {**ERR, "description": "unknown vehicle id"},
    409: {"model": ControlResult, "description": "the service answered and refused the command"},
}


def _recorder_error(exc: RecorderError) -> HTTPException:
    return HTTPException(exc.status, str(exc))


# --- the app -------------------------------------------------------------------------------


def create_app(
    settings: DashboardSettings,
    node: Node | None = None,
    *,
    env: EnvSettings | None = None,
    token: str | None = None,
    recordings_dir: Path | None = None,
) -> FastAPI:
    """The dashboard app. With ``node`` the app uses that bus session (and does not close it);
    without, it opens one from ``BusSettings()`` at start-up and closes it at shutdown.

    Raises :class:`resight_dashboard.settings.UnsafeSettings` outside development with no token.
    """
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
        node=node,
    )
    if node is not None:
        dash.bridge = Bridge(node, settings, dash.hub)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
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
            dash.node = await asyncio.to_thread(Node, bus_settings)
            dash.owns_node = True
            dash.bridge = Bridge(dash.node, settings, dash.hub)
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

    app = FastAPI(
        title="resight dashboard",
        version="0.1.0",
        description="Live view of the resight bus (rover RGB-D, drone video, renderer's view, top-down map, "
        "mission, service health) and guarded controls. Views need no token; every control needs "
        "`Authorization: Bearer <token>` and is logged with the operator (`X-Operator`) and the action.",
        lifespan=lifespan,
    )
    app.state.dash = dash
    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    # -- page and views -------------------------------------------------------------------
    @app.get("/", response_class=HTMLResponse, summary="The operator page", include_in_schema=False)
    async def index() -> FileResponse:
        return FileResponse(STATIC / "index.html", media_type="text/html")

    @app.get("/healthz", response_model=ServerHealth, summary="Is the dashboard up and on the bus")
    async def healthz(dash: D) -> ServerHealth:
        on_bus = dash.node is not None and not dash.node.closed.is_set()
        return ServerHealth(
            status="ok" if on_bus else "degraded",
            bus=on_bus,
            clients=dash.hub.n_clients,
            uptime_s=round(time.monotonic() - dash.started_t, 1),
        )

    @app.get("/api/vehicles", response_model=Vehicles, summary="Drone and rover ids (settings + seen on the bus)")
    async def vehicles(dash: D) -> Vehicles:
        return Vehicles(**dash.vehicles())

    @app.get(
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

    @app.get(
        "/api/services",
        summary="Services from liveliness, with their message rates",
        response_model=list[dict[str, Any]],
    )
    async def services(dash: D) -> list[dict[str, Any]]:
        return dash.bridge.services() if dash.bridge else []

    @app.get(
        "/api/ready",
        summary="Whether each drone's mission could start now, and what it still waits for",
        response_model=Readiness,
    )
    async def ready(dash: D) -> dict[str, Any]:
        return dash.bridge.readiness() if dash.bridge else {"drones": {}}

    @app.get(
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

    async def _image(dash: Dash, kind: str, vid: str, stream: str, key: str) -> Response:
        _need_vehicle(dash, kind, vid)
        got = None
        if dash.bridge is not None:
            # Unwatched the cameras are not subscribed: this subscribes and waits for the next frame.
            got = await asyncio.to_thread(dash.bridge.fresh_image, f"{kind}/{vid}/{stream}", settings.query_timeout_s)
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

    @app.get(
        "/api/rovers/{rover_id}/color.jpg",
        summary="Newest rover colour image",
        responses=img_responses,
        response_class=Response,
    )
    async def rover_color(dash: D, rover_id: RoverId) -> Response:
        return await _image(dash, "rover", rover_id, "color", keys.rover_preview(rover_id))

    @app.get(
        "/api/rovers/{rover_id}/depth.jpg",
        summary="Newest rover depth image, colourised",
        responses=img_responses,
        response_class=Response,
    )
    async def rover_depth(dash: D, rover_id: RoverId) -> Response:
        return await _image(dash, "rover", rover_id, "depth", keys.rover_preview(rover_id))

    @app.get(
        "/api/drones/{drone_id}/video.jpg",
        summary="Newest drone video frame",
        responses=img_responses,
        response_class=Response,
    )
    async def drone_video(dash: D, drone_id: DroneId) -> Response:
        return await _image(dash, "drone", drone_id, "video", keys.drone_video(drone_id))

    @app.get(
        "/api/drones/{drone_id}/render.jpg",
        summary="Renderer's view from the drone's tracked pose",
        responses=img_responses,
        response_class=Response,
    )
    async def drone_render(dash: D, drone_id: DroneId) -> Response:
        return await _image(dash, "drone", drone_id, "render", keys.RENDER_VIEW)

    @app.get("/api/clients", response_model=list[ClientStats], summary="Per-browser stream queues")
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

    @app.get("/api/audit", response_model=list[AuditEntry], summary="The latest controls: who, what, outcome")
    async def audit(dash: D) -> list[AuditEntry]:
        return list(dash.audit)

    @app.get("/api/recordings", response_model=RecordingList, summary="Recordings in the data folder")
    async def recordings(dash: D) -> RecordingList:
        st = await asyncio.to_thread(dash.recordings.status)
        files = await asyncio.to_thread(dash.recordings.list)
        return RecordingList(
            directory=str(dash.recordings.directory),
            status=RecorderStatus(**st),
            recordings=[RecordingFile(**f) for f in files],
        )

    @app.get(
        "/api/recordings/{name}",
        summary="Download a recording (MCAP)",
        response_class=FileResponse,
        responses={200: {"content": {"application/octet-stream": {}}}, 404: ERR},
    )
    async def recording_file(dash: D, name: Annotated[str, PathParam(max_length=120)]) -> FileResponse:
        try:
            p = dash.recordings.path_of(name)
        except RecorderError as exc:
            raise _recorder_error(exc) from None
        return FileResponse(p, media_type="application/octet-stream", filename=p.name)

    # -- controls ---------------------------------------------------------------------------
    @app.post(
        "/api/mission/start",
        response_model=ControlResult,
        responses=CONTROL_RESPONSES,
        summary="Start the mission (take-off → explore → capture → return → land)",
    )
    async def mission_start(
        dash: D, request: Request, operator: Operator, body: MissionStart | None = None
    ) -> JSONResponse:
        body = body or MissionStart()
        for d in body.drone_ids:
            _need_vehicle(dash, "drone", d)
        if body.rover_id is not None:
            _need_vehicle(dash, "rover", body.rover_id)
        rid = uuid.uuid4().hex
        msg = mission_pb2.MissionCommand(
            header=_header(),
            request_id=rid,
            kind=mission_pb2.MissionCommand.KIND_START,
            drone_ids=body.drone_ids,
            rover_id=body.rover_id or "",
            operator=operator,
        )
        return await _control(
            dash,
            request,
            operator,
            "mission.start",
            "mission",
            keys.MISSION_CMD,
            msg,
            mission_pb2.MissionCommandAck,
            dash.settings.command_timeout_s,
            _mission_verdict,
            rid,
            wait_ready_s=body.wait_ready_s,
        )

    @app.post(
        "/api/mission/abort",
        response_model=ControlResult,
        responses=CONTROL_RESPONSES,
        summary="Abort the mission: land at once (default) or hover",
    )
    async def mission_abort(
        dash: D, request: Request, operator: Operator, body: MissionAbort | None = None
    ) -> JSONResponse:
        body = body or MissionAbort()
        kind = (
            mission_pb2.MissionCommand.KIND_ABORT_LAND
            if body.mode == "land"
            else mission_pb2.MissionCommand.KIND_ABORT_HOVER
        )
        for d in body.drone_ids:
            _need_vehicle(dash, "drone", d)
        rid = uuid.uuid4().hex
        msg = mission_pb2.MissionCommand(
            header=_header(), request_id=rid, kind=kind, drone_ids=body.drone_ids, operator=operator
        )
        return await _control(
            dash,
            request,
            operator,
            f"mission.abort_{body.mode}",
            "mission",
            keys.MISSION_CMD,
            msg,
            mission_pb2.MissionCommandAck,
            dash.settings.command_timeout_s,
            _mission_verdict,
            rid,
        )

    def _drone_cmd(
        kind: drone_pb2.DroneCommand.Kind.ValueType, drone_id: str, operator: str
    ) -> tuple[str, drone_pb2.DroneCommand]:
        rid = uuid.uuid4().hex
        return rid, drone_pb2.DroneCommand(
            header=_header(), drone_id=drone_id, request_id=rid, kind=kind, operator=operator
        )

    @app.post(
        "/api/mission/park",
        response_model=ControlResult,
        responses=CONTROL_RESPONSES,
        summary="Clear the deck: the drone on it flies to its waiting place and lands there",
    )
    async def mission_park(dash: D, request: Request, operator: Operator, body: MissionPark) -> JSONResponse:
        _need_vehicle(dash, "drone", body.drone_id)
        rid = uuid.uuid4().hex
        msg = mission_pb2.MissionCommand(
            header=_header(),
            request_id=rid,
            kind=mission_pb2.MissionCommand.KIND_PARK,
            drone_ids=[body.drone_id],
            operator=operator,
        )
        return await _control(
            dash,
            request,
            operator,
            "mission.park",
            f"drone/{body.drone_id}",
            keys.MISSION_CMD,
            msg,
            mission_pb2.MissionCommandAck,
            dash.settings.command_timeout_s,
            _mission_verdict,
            rid,
        )

    @app.post(
        "/api/drones/{drone_id}/land",
        response_model=ControlResult,
        responses=CONTROL_RESPONSES,
        summary="Land the drone now (acknowledged when it has landed)",
    )
    async def drone_land(dash: D, request: Request, operator: Operator, drone_id: DroneId) -> JSONResponse:
        _need_vehicle(dash, "drone", drone_id)
        rid, msg = _drone_cmd(drone_pb2.DroneCommand.KIND_LAND, drone_id, operator)
        return await _control(
            dash,
            request,
            operator,
            "drone.land",
            f"drone/{drone_id}",
            keys.drone_cmd(drone_id),
            msg,
            drone_pb2.DroneCommandAck,
            dash.settings.drone_command_timeout_s,
            _drone_verdict,
            rid,
        )

    @app.post(
        "/api/drones/{drone_id}/emergency",
        response_model=ControlResult,
        responses=CONTROL_RESPONSES,
        summary="Emergency stop: motors off at once",
    )
    async def drone_emergency(dash: D, request: Request, operator: Operator, drone_id: DroneId) -> JSONResponse:
        _need_vehicle(dash, "drone", drone_id)
        rid, msg = _drone_cmd(drone_pb2.DroneCommand.KIND_EMERGENCY, drone_id, operator)
        return await _control(
            dash,
            request,
            operator,
            "drone.emergency",
            f"drone/{drone_id}",
            keys.drone_cmd(drone_id),
            msg,
            drone_pb2.DroneCommandAck,
            dash.settings.command_timeout_s,
            _drone_verdict,
            rid,
        )

    @app.post(
        "/api/rovers/{rover_id}/drive",
        response_model=ControlResult,
        responses=CONTROL_RESPONSES,
        summary="Drive the rover base (linear + angular speed for a duration)",
    )
    async def rover_drive(
        dash: D, request: Request, operator: Operator, rover_id: RoverId, body: Drive
    ) -> JSONResponse:
        _need_vehicle(dash, "rover", rover_id)
        s = dash.settings
        errors = []
        if abs(body.linear_mps) > s.max_linear_mps:
            errors.append(
                {
                    "loc": ["body", "linear_mps"],
                    "type": "less_than_equal",
                    "msg": f"|linear_mps| must be <= {s.max_linear_mps:g} m/s",
                    "input": body.linear_mps,
                }
            )
        if abs(body.angular_radps) > s.max_angular_radps:
            errors.append(
                {
                    "loc": ["body", "angular_radps"],
                    "type": "less_than_equal",
                    "msg": f"|angular_radps| must be <= {s.max_angular_radps:g} rad/s",
                    "input": body.angular_radps,
                }
            )
        if errors:
            raise HTTPException(422, errors)
        rid = uuid.uuid4().hex
        msg = rover_pb2.RoverCommand(
            header=_header(),
            rover_id=rover_id,
            request_id=rid,
            linear_mps=body.linear_mps,
            angular_radps=body.angular_radps,
            duration_s=body.duration_s,
            operator=operator,
        )
        action = f"rover.drive({body.linear_mps:+.2f} m/s, {body.angular_radps:+.2f} rad/s, {body.duration_s:g} s)"
        return await _control(
            dash,
            request,
            operator,
            action,
            f"rover/{rover_id}",
            keys.rover_cmd(rover_id),
            msg,
            rover_pb2.RoverCommandAck,
            dash.settings.command_timeout_s,
            _rover_verdict,
            rid,
        )

    rec_responses: dict[int | str, dict[str, Any]] = {
        **AUTH_RESPONSES,
        409: {**ERR, "description": "already recording / not recording"},
    }

    @app.post(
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
            dash.record(operator, _peer(request), "recording.start", body.name or "-", f"{exc.status}: {exc}")
            raise _recorder_error(exc) from None
        dash.record(operator, _peer(request), "recording.start", str(res["name"]), "started")
        return RecordingResult(ok=True, operator=operator, result=res)

    @app.post(
        "/api/recordings/stop",
        response_model=RecordingResult,
        responses=rec_responses,
        summary="Stop the current recording",
    )
    async def recording_stop(dash: D, request: Request, operator: Operator) -> RecordingResult:
        try:
            res = await asyncio.to_thread(dash.recordings.stop)
        except RecorderError as exc:
            dash.record(operator, _peer(request), "recording.stop", "-", f"{exc.status}: {exc}")
            raise _recorder_error(exc) from None
        dash.record(operator, _peer(request), "recording.stop", str(res["name"]), f"stopped ({res['bytes']} bytes)")
        return RecordingResult(ok=True, operator=operator, result=res)

    # -- live stream --------------------------------------------------------------------------
    @app.websocket("/ws")
    async def ws(websocket: WebSocket) -> None:
        """Telemetry as JSON text messages, images and the map as binary frames (newest only)."""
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

    return app


async def _send_loop(websocket: WebSocket, client: ClientSlots) -> None:
    while True:
        for item in await client.get_batch():
            if item.data is not None:
                await websocket.send_bytes(item.data)
            else:
                await websocket.send_text(item.text or "")
            client.sent += 1
