"""``python -m resight_dashboard``: the operator page on http://127.0.0.1:PORT/ over the bus."""

from __future__ import annotations

import logging
import os
import socket
import sys

import uvicorn
from resight import logs
from resight.bus.node import Node
from resight.runtime import Heartbeat, die_with_launcher, install_stop_signals, stand_by
from resight.settings import BusSettings, EnvSettings

from resight_dashboard.app import create_app
from resight_dashboard.settings import DashboardSettings, UnsafeSettings, resolve_token

log = logging.getLogger("resight_dashboard")


def bind(host: str, port: int) -> socket.socket:
    """A listening socket (port 0 = a free one), so the logged URL names the real port."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(128)
    sock.set_inheritable(True)
    return sock


def main() -> int:
    die_with_launcher()
    logs.configure("dashboard")
    if os.environ.get("RESIGHT_STANDBY") == "1" and not stand_by("dashboard", None):
        return 0
    try:
        settings, env, bus = DashboardSettings(), EnvSettings(), BusSettings()
        token, generated = resolve_token(settings, env)
    except (UnsafeSettings, ValueError) as exc:
        log.error("dashboard: refusing to start: %s", exc)
        return 2
    if generated:
        log.warning("RESIGHT_DASHBOARD_TOKEN is not set (development): controls need the generated token %s", token)
    try:
        sock = bind(settings.host, settings.port)
    except OSError as exc:
        log.error("dashboard: cannot listen on %s:%d: %s", settings.host, settings.port, exc)
        return 2
    node = Node(bus)
    heartbeat = Heartbeat(node, "dashboard", os.environ.get("RESIGHT_INSTANCE", "0"))
    try:
        app = create_app(settings, node, env=env, token=token)
        config = uvicorn.Config(
            app,
            log_config=None,
            access_log=False,
            lifespan="on",
            ws_ping_interval=settings.ws_ping_s,
            ws_ping_timeout=settings.ws_ping_s,
            # The binary frames are JPEGs: deflating them costs a core's tenth per browser and saves nothing.
            ws_per_message_deflate=False,
            timeout_graceful_shutdown=3,
        )
        server = uvicorn.Server(config)
        heartbeat.start()
        host, port = sock.getsockname()[:2]
        shown = f"[{host}]" if ":" in host else host
        log.info("dashboard: http://%s:%d/", shown, port)
        # uvicorn handles SIGINT / SIGTERM (graceful shutdown) and re-raises the signal afterwards into
        # the handler it found: install ours first, so that re-raise only lets us close the bus.
        install_stop_signals()
        server.run(sockets=[sock])
    finally:
        heartbeat.close()
        node.close()
        sock.close()
        log.info("dashboard stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
