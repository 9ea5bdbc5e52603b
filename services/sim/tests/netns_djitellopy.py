"""Runs INSIDE its own network namespace (``unshare -rn``, see test_tello_djitellopy.py): the real,
unmodified djitellopy client against the emulator. Prints one JSON line of measurements; exits
non-zero on failure."""

from __future__ import annotations

import json
import logging
import math
import sys
import time

import numpy as np


def main() -> int:
    from djitellopy import Tello
    from resight_sim.lockstep import SimConfig, Simulation
    from resight_sim.realtime import RealtimeRunner
    from resight_sim.tello.emulator import TelloEmulator

    logging.basicConfig(level=logging.WARNING)
    sim = Simulation(SimConfig(seed=3, drones=1))
    sim.drone("0").place(1.0, 0.0, 0.0, 0.0)
    sim.step(1e-3)
    runner = RealtimeRunner(sim, time_scale=2.0)
    emu = TelloEmulator(runner, "0", "127.0.0.1", 0, video_fps=30, render_hz=5.0)
    runner.start()
    emu.start()
    out: dict[str, object] = {}
    tello = Tello(host="127.0.0.1")
    tello.address = ("127.0.0.1", emu.port)
    tello.connect()
    out["battery"] = tello.query_battery()
    start = sim.truth()["drone/0"][:3, 3].copy()
    tello.takeoff()
    out["height_cm"] = tello.get_height()
    out["tof_cm"] = tello.get_distance_tof()
    with runner.lock:
        out["truth_z_m"] = float(sim.truth()["drone/0"][2, 3])
    tello.streamon()
    reader = tello.get_frame_read()
    for _ in range(4):
        tello.move_forward(50)
        tello.rotate_clockwise(90)
    frame = None
    t0 = time.monotonic()
    while time.monotonic() - t0 < 15:
        f = reader.frame
        if f is not None and f.shape == (720, 960, 3) and float(np.mean(f)) > 20:
            frame = f
            break
        time.sleep(0.1)
    out["frame_shape"] = list(frame.shape) if frame is not None else None
    out["frame_mean"] = float(np.mean(frame)) if frame is not None else None
    with runner.lock:
        T = sim.truth()["drone/0"]
    out["square_closure_m"] = float(math.hypot(T[0, 3] - start[0], T[1, 3] - start[1]))
    out["yaw_state_deg"] = tello.get_yaw()
    out["rejected"] = tello.send_command_with_return("forward 5")
    tello.land()
    with runner.lock:
        out["landed_flying"] = sim.drone("0").flying
        out["landed_z_m"] = float(sim.truth()["drone/0"][2, 3])
    tello.streamoff()
    reader.stop()
    out["frames_sent"] = emu.frames_sent
    tello.end()
    emu.close()
    runner.close()
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
