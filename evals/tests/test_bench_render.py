"""resight bench render: an Open3D comparison that hangs or crashes is reported, never waited for."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from resight_evals.bench_render import run_isolated


def test_a_hang_is_stopped_at_the_limit_and_reported(tmp_path: Path) -> None:
    # what VoxelBlockGrid.ray_cast does on a bad run (Open3D issue 6821): the same line forever
    spin = (
        "import time\n"
        "while True:\n"
        "    print('Reallocating 11744 fragments for EstimateRange', flush=True)\n"
        "    time.sleep(0.01)"
    )
    t0 = time.perf_counter()
    out = run_isolated([sys.executable, "-c", spin], 1.5, tmp_path / "log")
    assert time.perf_counter() - t0 < 10.0
    assert out["status"] == "timeout" and out["limit_s"] == 1.5
    assert out["log_tail"] == ["Reallocating 11744 fragments for EstimateRange"]  # repeated lines once


def test_a_crash_is_reported_with_its_signal(tmp_path: Path) -> None:
    out = run_isolated(
        [sys.executable, "-c", "import os; print('before the crash'); os.abort()"], 30.0, tmp_path / "log"
    )
    assert out["status"] == "crashed" and out["returncode"] == -6  # SIGABRT
    assert "before the crash" in out["log_tail"]


def test_a_clean_run_is_ok(tmp_path: Path) -> None:
    out = run_isolated([sys.executable, "-c", "pass"], 30.0, tmp_path / "log")
    assert out["status"] == "ok" and out["wall_s"] > 0
