"""Runs INSIDE its own user + network namespace (``unshare -rn``, see test_tello_own_address.py): it makes the
drone's network namespace, joins it to its own by a veth pair (198.18.77.1 the drone, 198.18.77.2 the client;
addresses that exist only in these namespaces), starts ``resight sim tello --host 198.18.77.1 --port 8889``
in the drone's namespace, and flies it with djitellopy given nothing but the drone's address. Prints one JSON
line of measurements; exits non-zero on failure."""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

DRONE, CLIENT = "198.18.77.1", "198.18.77.2"


def ip(*args: str, pid: int | None = None) -> None:
    argv = ["ip", *args] if pid is None else ["nsenter", "-t", str(pid), "-n", "--", "ip", *args]
    subprocess.run(argv, check=True, capture_output=True, timeout=10)


def drone_namespace() -> subprocess.Popen[bytes]:
    holder = subprocess.Popen(["unshare", "--net", "--", "sh", "-c", "ip link set lo up && exec sleep 100000"])
    own = os.readlink("/proc/self/ns/net")
    deadline = time.monotonic() + 10
    while True:
        with contextlib.suppress(OSError):
            if os.readlink(f"/proc/{holder.pid}/ns/net") != own:
                break
        if time.monotonic() > deadline:
            raise RuntimeError("the drone's namespace did not come up")
        time.sleep(0.02)
    ip("link", "add", "rs-client", "type", "veth", "peer", "name", "rs-tello")
    ip("link", "set", "rs-tello", "netns", str(holder.pid))
    ip("addr", "add", f"{CLIENT}/30", "dev", "rs-client")
    ip("link", "set", "rs-client", "up")
    ip("addr", "add", f"{DRONE}/30", "dev", "rs-tello", pid=holder.pid)
    ip("link", "set", "rs-tello", "up", pid=holder.pid)
    return holder


def wait_ready(deadline_s: float) -> dict[str, object]:
    """``command`` from a plain UDP socket until the emulator answers; then its first state datagram, which
    must come from the drone's address and port to this address's port 8890."""
    state = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    state.bind(("", 8890))
    state.settimeout(2.0)
    cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    cmd.settimeout(1.0)
    t_end = time.monotonic() + deadline_s
    reply = b""
    while time.monotonic() < t_end:
        cmd.sendto(b"command", (DRONE, 8889))
        try:
            reply, src = cmd.recvfrom(1024)
            break
        except TimeoutError:
            continue
    if reply != b"ok":
        raise RuntimeError(f"the emulator did not answer `command` within {deadline_s} s")
    data, state_src = state.recvfrom(2048)
    cmd.close()
    state.close()
    return {"command_reply_from": list(src), "state_from": list(state_src), "state_has_bat": b"bat:" in data}


def main() -> int:
    from djitellopy import Tello

    holder = drone_namespace()
    log = Path(os.environ.get("TMPDIR", "/tmp")) / f"resight-sim-tello-{os.getpid()}.log"
    with open(log, "wb") as f:
        emu = subprocess.Popen(
            ["nsenter", "-t", str(holder.pid), "-n", "--", sys.executable, "-m", "resight.cli", "sim", "tello",
             "--host", DRONE, "--port", "8889", "--time-scale", "2", "--render-hz", "5"],
            stdout=f, stderr=subprocess.STDOUT,
        )  # fmt: skip
    out: dict[str, object] = {}
    try:
        out.update(wait_ready(120.0))
        tello = Tello(host=DRONE)  # unmodified: the drone's address, the Tello's own ports
        tello.connect()
        out["battery"] = tello.query_battery()
        tello.takeoff()
        out["height_cm"] = tello.get_height()
        tello.streamon()
        reader = tello.get_frame_read()
        tello.move_forward(50)
        frame = None
        t0 = time.monotonic()
        while time.monotonic() - t0 < 20:
            f = reader.frame
            if f is not None and f.shape == (720, 960, 3) and float(np.mean(f)) > 20:
                frame = f
                break
            time.sleep(0.1)
        out["frame_shape"] = list(frame.shape) if frame is not None else None
        tello.land()
        # the "ok" of land can come before the next state datagram (10 Hz) says so: wait for that one
        deadline = time.monotonic() + 2.0
        while tello.get_height() != 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        out["height_after_land_cm"] = tello.get_height()
        tello.streamoff()
        reader.stop()
        tello.end()
    finally:
        emu.terminate()
        try:
            emu.wait(15)
        except subprocess.TimeoutExpired:
            emu.kill()
        holder.kill()
        holder.wait(5)
    out["emulator_exit"] = emu.returncode
    out["emulator_log_tail"] = log.read_text(errors="replace")[-600:]
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
