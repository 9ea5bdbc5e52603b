"""``python -m resight_map_store``: the durable map store (settings: ``RESIGHT_MAP_STORE_*``)."""

from __future__ import annotations

from resight.runtime import run_service

from resight_map_store.service import MapStoreService
from resight_map_store.settings import MapStoreSettings


def main() -> None:
    settings = MapStoreSettings()
    run_service("map_store", lambda node: MapStoreService(node, settings))


if __name__ == "__main__":
    main()
