"""``python -m resight_sim``: the simulator service (real time, ``RESIGHT_SIM_TIME_SCALE``)."""

from __future__ import annotations

from resight.runtime import run_service

from resight_sim.service import SimService
from resight_sim.settings import SimSettings


def main() -> None:
    settings = SimSettings()
    run_service("sim", lambda node: SimService(node, settings))


if __name__ == "__main__":
    main()
