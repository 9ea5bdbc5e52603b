"""``python -m resight_tracker``: VO + rover detection fused per drone (settings: ``RESIGHT_TRACKER_*``)."""

from __future__ import annotations

from resight.runtime import run_service

from resight_tracker.service import TrackerService
from resight_tracker.settings import TrackerSettings


def main() -> None:
    settings = TrackerSettings()
    run_service("tracker", lambda node: TrackerService(node, settings), prepare=TrackerService.preload)


if __name__ == "__main__":
    main()
