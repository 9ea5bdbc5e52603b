"""``resight doctor``'s map store check (see :mod:`resight.doctor`): the disk under the map store's
database has room, and the database's folder is writable."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from pydantic import ValidationError
from resight.doctor import Check, Context
from resight.settings import describe_error

from resight_map_store.settings import MapStoreSettings


def _existing(path: Path) -> Path:
    """The nearest folder of ``path`` that exists (the map store makes the rest)."""
    p = path.parent
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_disk(db: Path, min_free_gb: float) -> Check:
    folder = _existing(db)
    usage = shutil.disk_usage(folder)
    size_mb = (
        sum(f.stat().st_size for f in db.parent.glob(db.name + "*") if f.is_file()) / 1e6 if db.parent.is_dir() else 0.0
    )
    detail = f"{usage.free / 1e9:.1f} GB free of {usage.total / 1e9:.1f} GB under {db} (the map: {size_mb:.1f} MB)"
    if not os.access(folder, os.W_OK):
        return Check(
            "map_disk",
            False,
            f"{folder} is not writable by this user; {detail}",
            "give the service's user the folder (chown) or point RESIGHT_MAP_STORE_DB / RESIGHT_DATA_DIR elsewhere",
        )
    if usage.free < min_free_gb * 1e9:
        return Check(
            "map_disk",
            False,
            f"{detail}: below the {min_free_gb:g} GB needed",
            "free disk space, or point RESIGHT_MAP_STORE_DB / RESIGHT_DATA_DIR at a larger disk",
        )
    return Check("map_disk", True, detail)


def checks(ctx: Context) -> list[Check]:
    try:
        s = MapStoreSettings()
    except ValidationError as exc:
        return [Check("map_disk", False, describe_error(exc, "RESIGHT_MAP_STORE_"), "correct the setting named")]
    return [check_disk(s.db_path(), ctx.min_free_gb)]
