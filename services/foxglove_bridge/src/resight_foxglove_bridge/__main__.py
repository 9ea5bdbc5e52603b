"""``python -m resight_foxglove_bridge``: the bus, live, in Foxglove (settings: ``RESIGHT_FOXGLOVE_*``)."""

from __future__ import annotations

from resight.runtime import run_service

from resight_foxglove_bridge.service import FoxgloveBridgeService
from resight_foxglove_bridge.settings import FoxgloveSettings


def main() -> None:
    settings = FoxgloveSettings()
    run_service("foxglove_bridge", lambda node: FoxgloveBridgeService(node, settings))


if __name__ == "__main__":
    main()
