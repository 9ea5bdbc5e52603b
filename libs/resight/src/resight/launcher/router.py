"""``python -m resight.launcher.router``: the host's Zenoh router as a process of its own.

The launcher starts it first and supervises it like any service (restart with back-off, a standby that
takes over when it dies), so a router killed with ``kill -9`` is back in a fraction of a second and the
host's clients, which retry every ``RESIGHT_BUS_RECONNECT_S`` (0.1 s), find it again: the bus is out for
well under the mission's 2 s link-silent failsafe instead of for good.

Its settings come from the launcher as JSON in ``RESIGHT_LAUNCHER_ROUTER`` (the fields of
:class:`resight.settings.BusSettings`, mode ``router``), so a restarted or standby router opens exactly
the endpoints and config file the launcher resolved. It announces itself like a service
(``resight/alive/router/<instance>``, heartbeats with its pid) with one counter, ``router.routers``: the
other hosts' routers it is connected to.
"""

from __future__ import annotations

import json
import logging
import os
import threading

from resight.bus.node import Node
from resight.runtime import install_stop_signals, run_service
from resight.settings import BusSettings

ENV = "RESIGHT_LAUNCHER_ROUTER"


def settings_from_env() -> BusSettings:
    raw = os.environ.get(ENV, "")
    if not raw:
        raise SystemExit(f"{ENV} is not set: the router is started by the launcher (resight up)")
    try:
        fields = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise SystemExit(f"{ENV}: not JSON: {exc}") from None
    if not isinstance(fields, dict) or fields.get("mode") != "router":
        raise SystemExit(f"{ENV}: not a router's settings (mode must be router): {raw[:200]}")
    return BusSettings(**fields)


def settings_env(bus: BusSettings) -> str:
    """``bus`` as the value of :data:`ENV` (every field, so the child's own environment adds nothing)."""
    return bus.model_dump_json()


class Router:
    """Nothing to do but be there: the session routes; the counter says who else is connected."""

    def __init__(self, node: Node) -> None:
        self.node = node

    def start(self) -> None:
        return None

    def close(self) -> None:
        return None

    def health_counters(self) -> dict[str, float]:
        return {"router.routers": float(len(list(self.node.session.info.routers_zid())))}


CLOSE_S = 1.5  # the router keeps nothing: a close that takes longer (clients gone mid-handshake) is cut short


def main() -> None:
    bus = settings_from_env()
    stop = install_stop_signals()
    done = threading.Event()

    def serve() -> None:
        try:
            run_service("router", Router, bus=bus, stop=stop, prepare=lambda: None)  # a standby: imported, waiting
        finally:
            done.set()

    threading.Thread(target=serve, name="router", daemon=True).start()
    while not done.wait(0.5):
        if stop.is_set() and not done.wait(CLOSE_S):
            logging.getLogger(__name__).warning("router: closing took over %.1f s; exiting", CLOSE_S)
            logging.shutdown()
            os._exit(0)


if __name__ == "__main__":
    main()
