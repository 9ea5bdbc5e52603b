"""Guarded controls: the mission (start, abort, park), the drones (land, emergency), the rover's drive.
Each one is a query to its service, answered with the service's verdict and kept in the audit."""

from __future__ import annotations

import asyncio
import time
import uuid
from collections.abc import Callable
from typing import Any

from fastapi import APIRouter, HTTPException, Request, status
from fastapi.responses import JSONResponse
from google.protobuf.message import Message
from resight import readiness
from resight.bus import keys
from resight.bus.node import NobodyAnswers, RequestError
from resight.v1 import common_pb2, drone_pb2, mission_pb2, rover_pb2

from resight_dashboard.bridge import to_dict
from resight_dashboard.deps import D, Dash, DroneId, Operator, RoverId, need_vehicle, peer
from resight_dashboard.schemas import CONTROL_RESPONSES, ControlResult, Drive, MissionAbort, MissionPark, MissionStart

router = APIRouter()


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
    who = peer(request)
    if dash.node is None:
        dash.record(operator, who, action, target, "503: not connected to the bus")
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
        dash.record(operator, who, action, target, f"{code}: {detail}")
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
    dash.record(operator, who, action, target, f"{'accepted' if ok else 'refused'}: {detail}")
    return JSONResponse(result.model_dump(), status_code=200 if ok else 409)


def _mission_verdict(ack: mission_pb2.MissionCommandAck) -> tuple[bool, str]:
    return ack.accepted, ack.error or f"accepted (mission {ack.mission_id or '?'})"


def _drone_verdict(ack: drone_pb2.DroneCommandAck) -> tuple[bool, str]:
    ok = ack.outcome == drone_pb2.DroneCommandAck.OUTCOME_OK
    name = drone_pb2.DroneCommandAck.Outcome.Name(ack.outcome)
    return ok, ack.error or name


def _rover_verdict(ack: rover_pb2.RoverCommandAck) -> tuple[bool, str]:
    return ack.accepted, ack.error or "accepted"


@router.post(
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
        need_vehicle(dash, "drone", d)
    if body.rover_id is not None:
        need_vehicle(dash, "rover", body.rover_id)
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


@router.post(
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
        need_vehicle(dash, "drone", d)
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


@router.post(
    "/api/mission/park",
    response_model=ControlResult,
    responses=CONTROL_RESPONSES,
    summary="Clear the deck: the drone on it flies to its waiting place and lands there",
)
async def mission_park(dash: D, request: Request, operator: Operator, body: MissionPark) -> JSONResponse:
    need_vehicle(dash, "drone", body.drone_id)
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


@router.post(
    "/api/drones/{drone_id}/land",
    response_model=ControlResult,
    responses=CONTROL_RESPONSES,
    summary="Land the drone now (acknowledged when it has landed)",
)
async def drone_land(dash: D, request: Request, operator: Operator, drone_id: DroneId) -> JSONResponse:
    need_vehicle(dash, "drone", drone_id)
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


@router.post(
    "/api/drones/{drone_id}/emergency",
    response_model=ControlResult,
    responses=CONTROL_RESPONSES,
    summary="Emergency stop: motors off at once",
)
async def drone_emergency(dash: D, request: Request, operator: Operator, drone_id: DroneId) -> JSONResponse:
    need_vehicle(dash, "drone", drone_id)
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


@router.post(
    "/api/rovers/{rover_id}/drive",
    response_model=ControlResult,
    responses=CONTROL_RESPONSES,
    summary="Drive the rover base (linear + angular speed for a duration)",
)
async def rover_drive(dash: D, request: Request, operator: Operator, rover_id: RoverId, body: Drive) -> JSONResponse:
    need_vehicle(dash, "rover", rover_id)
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
