"""Settings shared by every process: the bus and the environment (dev / prod).

Build settings in ``main()``, never at import time. Bad values fail at start with a message that
names the setting.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Annotated, Literal

import zenoh
from pydantic import Field, ValidationError, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"

_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/(\[[0-9a-fA-F:.]+\]|[^/:\[\]]+):(\d{1,5})(#.*)?$")


def check_endpoint(text: str, setting: str) -> str:
    m = _ENDPOINT.match(text.strip())
    if not m or not 0 < int(m.group(3)) < 65536:
        raise ValueError(f"{setting}: unparsable Zenoh endpoint {text!r} (expected e.g. tcp/127.0.0.1:7447)")
    return text.strip()


def split_list(value: object) -> object:
    """A list setting from the environment: a JSON list or comma-separated text (a bare number is one item)."""
    if isinstance(value, str):
        text = value.strip()
        if text.startswith("["):
            return json.loads(text)
        return [part.strip() for part in text.split(",") if part.strip()]
    if isinstance(value, int):
        return [str(value)]
    return value


class BusSettings(BaseSettings):
    """How a process joins the Zenoh bus. Environment: ``RESIGHT_BUS_*``."""

    model_config = SettingsConfigDict(env_prefix="RESIGHT_BUS_", extra="ignore")

    mode: Literal["router", "peer", "client"] = "client"
    # Endpoints to connect to (comma separated in the environment).
    # NoDecode: the env value is a comma-separated list (or JSON list), parsed by _parse_list.
    connect: Annotated[list[str], NoDecode] = Field(default_factory=lambda: [DEFAULT_ROUTER])
    # Endpoints to listen on; empty for clients. Routers default to loopback only.
    listen: Annotated[list[str], NoDecode] = Field(default_factory=list)
    shared_memory: bool = False
    # JSON5 Zenoh config file applied first (the escape hatch for anything not modelled here).
    config_file: Path | None = None
    # Prefix all keys (used by tests to isolate runs on one router).
    key_prefix: str = ""
    # How long a client keeps trying to reach its router at start, seconds.
    connect_timeout_s: float = 10.0
    # A client whose router went away tries again this often (s): a restarted router is found within it.
    reconnect_s: float = 0.1
    # Routers: a link that cannot take a reliable ("block") message for this long is closed, s. Zenoh's
    # default is 5 s, and while it waits the router forwards nothing else from that sender: a cut
    # Wi-Fi link to the ground stalled the rover's own drone state for 4.4 s (the mission's 2 s
    # link-silent failsafe fired). A closed link to another router is opened again by its side.
    block_close_s: float = Field(1.0, gt=0.0, le=60.0)

    @field_validator("connect", "listen", mode="before")
    @classmethod
    def _parse_list(cls, value: object) -> object:
        return split_list(value)

    @field_validator("connect", "listen")
    @classmethod
    def _check(cls, value: list[str], info: object) -> list[str]:
        name = getattr(info, "field_name", "endpoint")
        return [check_endpoint(v, f"RESIGHT_BUS_{str(name).upper()}") for v in value]

    @field_validator("config_file")
    @classmethod
    def _exists(cls, value: Path | None) -> Path | None:
        if value is not None and not value.is_file():
            raise ValueError(f"RESIGHT_BUS_CONFIG_FILE: no such file {str(value)!r}")
        return value

    def zenoh_config(self) -> zenoh.Config:
        """A ``zenoh.Config``: loopback by default, multicast scouting off."""
        conf = zenoh.Config.from_file(str(self.config_file)) if self.config_file else zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        # With a config file, its endpoints stand unless a setting names them explicitly.
        from_file = self.config_file is not None
        if not from_file or "connect" in self.model_fields_set:
            conf.insert_json5("connect/endpoints", json.dumps(self.connect))
        if not from_file or "listen" in self.model_fields_set:
            listen = self.listen
            if self.mode == "router" and not listen:
                listen = [DEFAULT_ROUTER]
            conf.insert_json5("listen/endpoints", json.dumps(listen))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("transport/shared_memory/enabled", json.dumps(self.shared_memory))
        if self.mode == "client":
            conf.insert_json5("connect/timeout_ms", json.dumps(int(self.connect_timeout_s * 1000)))
            conf.insert_json5("connect/exit_on_failure", "true")
            ms = max(10, int(self.reconnect_s * 1000))
            retry = {"period_init_ms": ms, "period_max_ms": max(ms, 1000), "period_increase_factor": 2.0}
            conf.insert_json5("connect/retry", json.dumps(retry))
        if self.mode == "router":
            # another router (the other host's) that dropped out is tried again within a second
            retry = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2.0}
            conf.insert_json5("connect/retry", json.dumps(retry))
            conf.insert_json5(
                "transport/link/tx/queue/congestion_control/block/wait_before_close",
                json.dumps(int(self.block_close_s * 1_000_000)),  # µs
            )
        return conf

    def key(self, key: str) -> str:
        """Apply the key prefix (empty outside tests)."""
        return f"{self.key_prefix.rstrip('/')}/{key}" if self.key_prefix else key


class EnvSettings(BaseSettings):
    """Deployment environment. ``RESIGHT_ENV=dev`` allows unsafe defaults (no dashboard token)."""

    model_config = SettingsConfigDict(env_prefix="RESIGHT_", extra="ignore")

    env: Literal["dev", "prod"] = "dev"
    log_level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = "INFO"


def describe_error(exc: ValidationError, env_prefix: str = "RESIGHT_BUS_") -> str:
    """One line naming every bad setting of a settings class built from ``env_prefix`` variables.

    Our validators' messages already start with the variable (``RESIGHT_BUS_CONNECT: ...``);
    pydantic's own ones get it put in front (``RESIGHT_BUS_CONNECT_TIMEOUT_S: Input should be ...``).
    """
    parts = []
    for err in exc.errors():
        msg = str(err.get("msg", "")).removeprefix("Value error, ")
        loc = "_".join(str(x) for x in err.get("loc", ()) if not isinstance(x, int))
        parts.append(msg if msg.startswith("RESIGHT_") else f"{env_prefix}{loc.upper()}: {msg}")
    return "; ".join(parts)
