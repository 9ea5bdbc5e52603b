"""Runs INSIDE its own network namespace (see test_tello_djitellopy.py): two emulated drones on
127.0.0.1 and 127.0.0.2, two unmodified djitellopy clients in one process. Prints one JSON line."""

from __future__ import annotations

import json
import logging
import sys


def main() -> int:
    from djitellopy import Tello
    from resight_sim.lockstep import SimConfig, Simulation
    from resight_sim.realtime import RealtimeRunner
    from resight_sim.tello.emulator import TelloEmulator

    logging.basicConfig(level=logging.WARNING)
    sim = Simulation(SimConfig(seed=5, drones=2))
    runner = RealtimeRunner(sim, time_scale=3.0)
    emus = [TelloEmulator(runner, str(i), f"127.0.0.{1 + i}", 0, render_hz=1.0) for i in range(2)]
    runner.start()
    for e in emus:
        e.start()
    tellos = []
    for i, e in enumerate(emus):
        t = Tello(host=f"127.0.0.{1 + i}")
        t.address = (f"127.0.0.{1 + i}", e.port)
        t.connect()
        tellos.append(t)
    out: dict[str, object] = {}
    tellos[1].takeoff()
    out["flying"] = [sim.drone(str(i)).flying for i in range(2)]
    out["heights_cm"] = [t.get_height() for t in tellos]
    out["tof_cm"] = [t.get_distance_tof() for t in tellos]
    tellos[1].move_up(50)
    out["heights_after_up_cm"] = [t.get_height() for t in tellos]
    tellos[1].land()
    for t in tellos:
        t.end()
    for e in emus:
        e.close()
    runner.close()
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
