"""Logging set-up shared by services and the command line."""

from __future__ import annotations

import logging
import os
import sys


def configure(service: str | None = None, level: str | None = None) -> None:
    """Log to stderr as ``LEVEL name: message`` (the launcher adds the service prefix and time)."""
    lvl = (level or os.environ.get("RESIGHT_LOG_LEVEL") or "INFO").upper()
    fmt = "%(asctime)s %(levelname)s %(name)s: %(message)s"
    logging.basicConfig(level=lvl, format=fmt, stream=sys.stderr, force=True)
    if service:
        logging.getLogger(__name__).debug("logging configured for %s", service)
