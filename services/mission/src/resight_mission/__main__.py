"""python -m resight_mission: the mission service."""

from __future__ import annotations

from resight.render import warmup
from resight.runtime import run_service

from resight_mission.service import MissionService
from resight_mission.settings import MissionSettings


def main() -> None:
    settings = MissionSettings()
    run_service("mission", lambda node: MissionService(node, settings), bus=settings.bus, prepare=warmup)


if __name__ == "__main__":
    main()
