"""A tiny real service for launcher and bad-input tests: republishes what it receives.

``python -m resight.testing.echo_service`` subscribes to ``RESIGHT_ECHO_IN_KEY`` (default
``keys.echo(name, "in")``) through a ring channel, decodes each payload as ``RESIGHT_ECHO_MESSAGE``
(default ``resight.v1.DroneState``) and republishes it unchanged on ``RESIGHT_ECHO_OUT_KEY``
(default ``keys.echo(name, "out")``). It runs under :func:`resight.runtime.run_service` as service
``RESIGHT_ECHO_NAME`` (default ``echo``), so it has a liveliness token, a heartbeat and
SIGINT/SIGTERM shutdown like every other service. A malformed or wrong-schema payload gets one
WARNING (from the bus library) and is dropped; the service keeps echoing.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
from typing import Any

from google.protobuf.message import Message
from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from resight.bus import codec, keys
from resight.bus.channels import RingChannel
from resight.bus.node import Node, Publisher

log = logging.getLogger(__name__)


class EchoSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="RESIGHT_ECHO_", extra="ignore")

    name: str = ""  # "" = RESIGHT_SERVICE_NAME (set by the launcher), else "echo"
    in_key: str = ""  # "" = keys.echo(name, "in")
    out_key: str = ""  # "" = keys.echo(name, "out")
    message: str = "resight.v1.DroneState"
    ring: int = Field(default=8, ge=1)
    # Seconds of a `sleep` grandchild to spawn (0 = none): lets launcher tests check that a stop
    # leaves no grandchild behind.
    spawn_sleep_s: float = 0.0
    # Ignore SIGTERM (a stuck service): lets launcher tests check the SIGKILL after the grace period.
    ignore_sigterm: bool = False

    def service_name(self) -> str:
        return self.name or os.environ.get("RESIGHT_SERVICE_NAME") or "echo"

    def keys(self) -> tuple[str, str]:
        name = self.service_name()
        return (self.in_key or keys.echo(name, "in"), self.out_key or keys.echo(name, "out"))


class EchoService:
    def __init__(self, node: Node, settings: EchoSettings) -> None:
        self.node, self.settings = node, settings
        try:
            self.msg_type: type[Message] = codec.message_class(settings.message)
        except codec.DecodeError as exc:
            raise ValueError(f"RESIGHT_ECHO_MESSAGE: {exc}") from None
        self.in_key, self.out_key = settings.keys()
        self._pub: Publisher[Any] | None = None
        self.echoed = 0
        self._sleeper: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        self._pub = self.node.publisher(self.out_key, self.msg_type, sensor=False)
        self.node.subscribe(self.in_key, self.msg_type, self._on_msg, channel=RingChannel(self.settings.ring))
        if self.settings.ignore_sigterm:
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            log.info("ignoring SIGTERM")
        if self.settings.spawn_sleep_s > 0:
            self._sleeper = subprocess.Popen(["sleep", f"{self.settings.spawn_sleep_s:g}"])
            log.info("spawned grandchild pid %d", self._sleeper.pid)
        log.info("echoing %s -> %s as %s", self.in_key, self.out_key, self.settings.message)

    def _on_msg(self, msg: Message, key: str) -> None:
        assert self._pub is not None
        self._pub.put(msg)
        self.echoed += 1

    def close(self) -> None:
        if self._sleeper is not None:
            self._sleeper.terminate()
            self._sleeper.wait(timeout=2.0)
        if self._pub is not None:
            self._pub.undeclare()
            self._pub = None
