"""The emulated Tello at an address of its own (issue 13, item 6): ``resight sim tello`` on 198.18.77.1:8889 in
a network namespace joined to the client's by a veth pair, flown by djitellopy given nothing but that address;
and which addresses the emulator accepts."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from resight_sim.service import drone_host
from resight_sim.tello.emulator import _allowed_peer, check_host

HERE = Path(__file__).parent


def test_the_emulator_listens_on_loopback_or_a_namespace_address_only() -> None:
    assert check_host("127.0.0.1") == "127.0.0.1"
    assert check_host("198.18.0.1") == "198.18.0.1"
    assert check_host("198.19.255.254") == "198.19.255.254"
    for bad in ("192.168.10.1", "10.0.0.1", "0.0.0.0", "198.20.0.1"):
        with pytest.raises(ValueError, match=f"emulator host {bad} is neither a loopback address"):
            check_host(bad)
    with pytest.raises(ValueError, match="numeric IPv4"):
        check_host("tello.local")
    assert drone_host("198.18.0.1", 2) == "198.18.0.3"  # the sim service's drone i: host + i
    assert _allowed_peer("198.18.0.1", "198.18.0.2") and not _allowed_peer("198.18.0.1", "127.0.0.1")
    assert _allowed_peer("127.0.0.1", "127.0.0.5") and not _allowed_peer("127.0.0.1", "198.18.0.2")


def test_cli_refuses_another_address(capsys: pytest.CaptureFixture[str]) -> None:
    import argparse

    from resight_sim import cli

    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    args = parser.parse_args(["tello", "--host", "192.168.10.1"])
    assert cli.run(args) == 2
    assert "192.168.10.1 is neither a loopback address" in capsys.readouterr().err


def _veth_ok() -> bool:
    if shutil.which("unshare") is None or shutil.which("nsenter") is None or shutil.which("ip") is None:
        return False
    probe = "ip link set lo up && unshare --net true && ip link add rs-probe0 type veth peer name rs-probe1"
    return subprocess.run(["unshare", "-rn", "sh", "-c", probe], capture_output=True).returncode == 0


@pytest.mark.slow
def test_djitellopy_flies_the_tello_at_its_own_address() -> None:
    if not _veth_ok():
        pytest.skip("unshare -rn with a veth pair is not available here")
    script = HERE / "netns_tello_own_address.py"
    r = subprocess.run(
        ["unshare", "-rn", "sh", "-c", f"ip link set lo up; exec {sys.executable} {script}"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["command_reply_from"] == ["198.18.77.1", 8889]  # the drone's own address and the Tello's port
    assert out["state_from"] == ["198.18.77.1", 8889] and out["state_has_bat"]  # state to our 8890
    assert 0 < out["battery"] <= 100
    assert 60 <= out["height_cm"] <= 100, out
    assert out["frame_shape"] == [720, 960, 3], out  # video to our 11111
    assert out["height_after_land_cm"] == 0
