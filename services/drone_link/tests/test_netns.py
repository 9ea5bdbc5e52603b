"""djitellopy through drone_link against the simulator's Tello emulator, in its own network namespace
(``unshare -rn``): nothing can reach 192.168.10.1 or leave loopback, and djitellopy's fixed ports are
this namespace's alone."""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).parent


def _netns_ok() -> bool:
    if shutil.which("unshare") is None:
        return False
    r = subprocess.run(["unshare", "-rn", "sh", "-c", "ip link set lo up"], capture_output=True)
    return r.returncode == 0


def _pytest_in_netns(script: str, timeout_s: float) -> None:
    """Run one of this folder's netns_*.py test files inside ``unshare -rn`` (loopback only)."""
    if importlib.util.find_spec("resight_sim.cli") is None:
        pytest.skip("the simulator's Tello emulator (resight_sim.cli) is not installed yet")
    if not _netns_ok():
        pytest.skip("unshare -rn (user + network namespaces) is not available here")
    env = dict(os.environ, RESIGHT_NETNS="1")
    inner = f"exec {sys.executable} -m pytest -q -x -p no:cacheprovider {HERE / script}"
    r = subprocess.run(
        ["unshare", "-rn", "sh", "-c", f"ip link set lo up; {inner}"],
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]


@pytest.mark.slow
@pytest.mark.netns
def test_flight_through_drone_link_in_netns() -> None:
    _pytest_in_netns("netns_flight.py", 180)


@pytest.mark.slow
@pytest.mark.netns
def test_two_drones_on_two_loopback_addresses_in_netns() -> None:
    _pytest_in_netns("netns_two_drones.py", 240)


@pytest.mark.slow
@pytest.mark.netns
def test_late_video_stream_in_netns() -> None:
    _pytest_in_netns("netns_video.py", 120)
