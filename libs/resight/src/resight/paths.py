"""Run-time folders shared by the launcher and the services.

``RESIGHT_RUN_DIR`` (set by the launcher for every child) holds pid files, the simulated rover's
serial-port link and other per-stack rendezvous files; ``RESIGHT_DATA_DIR`` holds durable data
(the map store's database, recordings).
"""

from __future__ import annotations

import os
from pathlib import Path


def run_dir() -> Path:
    p = Path(os.environ.get("RESIGHT_RUN_DIR") or Path.home() / ".cache" / "resight" / "run")
    p.mkdir(parents=True, exist_ok=True)
    return p


def data_dir() -> Path:
    p = Path(os.environ.get("RESIGHT_DATA_DIR") or Path.home() / ".local" / "share" / "resight")
    p.mkdir(parents=True, exist_ok=True)
    return p


def rover_serial_link(rover_id: str) -> Path:
    """Symlink the simulator points at its rover base's pseudo-terminal; the rover driver opens it."""
    return run_dir() / f"rover-{rover_id}.tty"


def write_atomic(path: Path, text: str) -> None:
    """``text`` into ``path`` as one step (a new file renamed over the old): a reader, or the process
    after a ``kill -9`` mid-write, finds the old content or the new, never half. OSError as the OS says."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
