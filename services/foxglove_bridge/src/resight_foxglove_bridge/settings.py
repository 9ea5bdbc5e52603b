"""Settings of ``python -m resight_foxglove_bridge`` (environment ``RESIGHT_FOXGLOVE_*``)."""

from __future__ import annotations

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict
from resight.bus import keys
from resight.settings import split_list

# Foxglove's "Open connection" dialog offers ws://localhost:8765 unless told otherwise.
DEFAULT_PORT = 8765

# Always bridged: the small streams (poses, states, the drone's H.264, detections, the map's stats and
# corrections, the mission, the simulator's truth). The camera frames and keyframes (megabytes a second,
# and a rover preview that is made only while someone subscribes) are bridged only while a Foxglove
# client subscribes to one of their channels (pipeline.ON_DEMAND).
LIGHT_KEYS = [
    *(keys.vehicle_any("rover", t) for t in ("odom", "pose", "detection")),
    *(keys.vehicle_any("drone", t) for t in ("state", "video", "ack", "link", "pose", "handover")),
    keys.MAP_STATS,
    keys.MAP_CORRECTION,
    keys.MISSION_STATUS,
    keys.SIM_TRUTH_ALL,
]


class FoxgloveSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="RESIGHT_FOXGLOVE_", extra="ignore")

    # The WebSocket server's address. The protocol has no authentication: keep it on loopback and
    # reach it through an SSH tunnel (README) unless the network is trusted. Port 0 = any free port.
    host: str = "127.0.0.1"
    port: int = Field(DEFAULT_PORT, ge=0, le=65535)
    # What is always bridged (Zenoh key expressions, comma separated), as `resight record`'s KEY_EXPR;
    # `resight/**` bridges everything all the time (the cameras too, watched or not).
    key_exprs: list[str] = Field(default_factory=lambda: list(LIGHT_KEYS))
    # The camera streams and keyframes of these rovers (and of any rover seen on the bus) are advertised
    # from the start and subscribed only while a client watches one of their channels.
    rovers: list[str] = Field(default_factory=lambda: ["0"])
    with_health: bool = False  # also the 1 Hz resight/health/** heartbeats
    # samples waiting between Zenoh's callback and the bridge's thread; beyond it the oldest is dropped
    queue: int = Field(256, ge=8, le=100_000)
    # The map as a point cloud: looked for at most once a period (when its version changed and a
    # client watches it), at most this many points.
    map_period_s: float = Field(2.0, gt=0.0, le=600.0)
    map_max_points: int = Field(100_000, ge=1, le=5_000_000)
    query_timeout_s: float = Field(2.0, gt=0.0, le=60.0)
    # Trajectories (PosesInFrame per pose key): points kept, spacing between kept points (m), and how
    # often the whole line is sent (Hz).
    trajectory_points: int = Field(2000, ge=2, le=100_000)
    trajectory_spacing_m: float = Field(0.02, ge=0.0, le=10.0)
    trajectory_hz: float = Field(2.0, gt=0.0, le=60.0)
    # Each client's outgoing buffer, messages (the oldest is dropped when a client is slow).
    client_backlog: int = Field(256, ge=8, le=100_000)

    @field_validator("key_exprs", "rovers", mode="before")
    @classmethod
    def _split(cls, v: object) -> object:
        return split_list(v)

    @field_validator("key_exprs")
    @classmethod
    def _check(cls, v: list[str]) -> list[str]:
        if not v:
            raise ValueError("RESIGHT_FOXGLOVE_KEY_EXPRS: give at least one key expression")
        bad = [e for e in v if not e.startswith(keys.ROOT)]
        if bad:
            raise ValueError(f"RESIGHT_FOXGLOVE_KEY_EXPRS: {bad} not under {keys.ROOT}/")
        return v

    @field_validator("rovers")
    @classmethod
    def _check_ids(cls, v: list[str]) -> list[str]:
        bad = [i for i in v if not keys.is_id(i)]
        if bad:
            raise ValueError(f"RESIGHT_FOXGLOVE_ROVERS: invalid id(s) {bad} (letters, digits, '_', '-', '.')")
        return v
