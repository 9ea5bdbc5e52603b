"""The dashboard API's request and response bodies, and the error responses its routes declare."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

ID_PATTERN = r"^[A-Za-z0-9_.-]{1,64}$"
OPERATOR_PATTERN = r"^[A-Za-z0-9_.@ -]{1,64}$"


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


CONTROL_RESPONSES: dict[int | str, dict[str, Any]] = {
    **AUTH_RESPONSES,
    404: {**ERR, "description": "unknown vehicle id"},
    409: {"model": ControlResult, "description": "the service answered and refused the command"},
}
