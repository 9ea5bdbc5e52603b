"""What the stack's command-line tools share: a client node from ``--connect`` / the environment
with errors that name the setting, and stdout / stderr output (``--json`` = one object on stdout)."""

from __future__ import annotations

import json
import sys
from typing import Any

import zenoh
from pydantic import ValidationError

from resight.bus.node import Node
from resight.settings import BusSettings, describe_error


class CliError(Exception):
    """A failure to report on stderr with an exit code; the message names what was wrong."""

    def __init__(self, message: str, code: int = 2) -> None:
        super().__init__(message)
        self.code = code


def client_settings(connect: str | None = None, **overrides: Any) -> BusSettings:
    """Client settings from RESIGHT_BUS_*, with ``--connect`` (comma separated) taking precedence."""
    kwargs: dict[str, Any] = {"mode": "client", **overrides}
    if connect:
        kwargs["connect"] = connect
    try:
        return BusSettings(**kwargs)
    except ValidationError as exc:
        raise CliError(describe_error(exc).replace("RESIGHT_BUS_CONNECT", "--connect / RESIGHT_BUS_CONNECT")) from None


def client_node(settings: BusSettings) -> Node:
    """Open a client node; a router that does not answer is a :class:`CliError` (exit code 1)."""
    try:
        return Node(settings)
    except zenoh.ZError as exc:
        endpoints = ", ".join(settings.connect)
        raise CliError(f"no router answering at {endpoints} (--connect / RESIGHT_BUS_CONNECT): {exc}", 1) from None


def out(text: str) -> None:
    sys.stdout.write(text + "\n")
    sys.stdout.flush()


def err(text: str) -> None:
    sys.stderr.write(text + "\n")
    sys.stderr.flush()


def emit(result: dict[str, Any], as_json: bool, text: str) -> None:
    """The one JSON object with ``--json``, else the human line."""
    out(json.dumps(result) if as_json else text)
