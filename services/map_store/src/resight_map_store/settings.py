"""Settings of the map store (environment ``RESIGHT_MAP_STORE_*``)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict
from resight.paths import data_dir


class MapStoreSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="RESIGHT_MAP_STORE_", extra="ignore")

    # SQLite database file (WAL mode); default <RESIGHT_DATA_DIR>/map_store.sqlite
    db: Path | None = None
    voxel_m: float = Field(0.01, ge=0.002, le=0.2)  # fusion voxel edge, metres
    max_depth_m: float = Field(6.0, gt=0.1, le=20.0)  # depth beyond this is ignored, metres
    drone_color_weight: float = Field(64.0, ge=0.0)  # weight of a drone scene's colour
    stats_period_s: float = Field(1.0, gt=0.0)  # MapStats publishing period, seconds

    @field_validator("db")
    @classmethod
    def _parent_ok(cls, v: Path | None) -> Path | None:
        if v is not None and v.exists() and v.is_dir():
            raise ValueError(f"RESIGHT_MAP_STORE_DB: {str(v)!r} is a folder, expected a database file")
        return v

    def db_path(self) -> Path:
        return self.db if self.db is not None else data_dir() / "map_store.sqlite"
