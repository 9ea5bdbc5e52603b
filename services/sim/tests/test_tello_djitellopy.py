"""djitellopy 2.5.0, unmodified, against the emulator — in its own network namespace
(``unshare -rn``): nothing can leave loopback and djitellopy's fixed ports are the namespace's."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).parent


def _netns_ok() -> bool:
    if shutil.which("unshare") is None:
        return False
    return subprocess.run(["unshare", "-rn", "sh", "-c", "ip link set lo up"], capture_output=True).returncode == 0


@pytest.mark.slow
def test_djitellopy_flies_a_square_in_netns() -> None:
    if not _netns_ok():
        pytest.skip("unshare -rn (user + network namespaces) is not available here")
    script = HERE / "netns_djitellopy.py"
    r = subprocess.run(
        ["unshare", "-rn", "sh", "-c", f"ip link set lo up; exec {sys.executable} {script}"],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["frame_shape"] == [720, 960, 3] and out["frame_mean"] > 20
    assert 60 <= out["height_cm"] <= 100  # take-off to ~0.8 m
    assert abs(out["tof_cm"] / 100 - (out["truth_z_m"] - 0.0205)) < 0.06
    assert 0 < out["battery"] <= 100
    assert out["square_closure_m"] < 0.4  # 4 x 50 cm with ~15 % errors
    assert out["rejected"] == "out of range"
    assert out["landed_flying"] is False and out["landed_z_m"] < 0.05
    assert out["frames_sent"] > 50


@pytest.mark.slow
def test_two_drones_on_two_loopback_addresses() -> None:
    if not _netns_ok():
        pytest.skip("unshare -rn (user + network namespaces) is not available here")
    script = HERE / "netns_swarm.py"
    r = subprocess.run(
        ["unshare", "-rn", "sh", "-c", f"ip link set lo up; exec {sys.executable} {script}"],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["flying"] == [False, True]
    h0, h1 = out["heights_cm"]
    assert h0 == 0 and 60 <= h1 <= 100  # each client sees its own drone
    assert out["tof_cm"][0] == 10 and out["tof_cm"][1] > 60
    assert out["heights_after_up_cm"][1] - h1 >= 35  # up 50 with ≤ ~10 % error
