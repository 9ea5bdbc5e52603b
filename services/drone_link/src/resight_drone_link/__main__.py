"""``python -m resight_drone_link``: the drone link service (settings: ``RESIGHT_DRONE_LINK_*``)."""

from __future__ import annotations

from resight.runtime import run_service

from resight_drone_link.service import DroneLinkService
from resight_drone_link.settings import DroneLinkSettings


def main() -> None:
    settings = DroneLinkSettings()
    run_service("drone_link", lambda node: DroneLinkService(node, settings))


if __name__ == "__main__":
    main()
