"""``python -m resight_rover_sensing``: RGB-D frames, wheel odometry, relocalized rover pose
(settings: ``RESIGHT_ROVER_SENSING_*``)."""

from __future__ import annotations

from resight.runtime import run_service

from resight_rover_sensing.service import RoverSensingService
from resight_rover_sensing.settings import RoverSensingSettings


def main() -> None:
    settings = RoverSensingSettings()
    run_service("rover_sensing", lambda node: RoverSensingService(node, settings))


if __name__ == "__main__":
    main()
