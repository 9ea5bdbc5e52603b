"""resight bench sim: ms per rover RGB-D frame, ms per drone camera frame (render + H.264), and
the CPU seconds the simulator spends per simulated second with every sensor at its nominal rate
(rover RGB-D 15 Hz with protobuf encoding, drone video 30 fps H.264, Tello state 10 Hz, truth
30 Hz, UGV feedback 20 Hz, physics 60 Hz), while the rover drives and the drone flies.

``cpu_per_sim_s`` uses the service's default drone render rate (``--render-hz``, fresh renders
per second; the other video frames re-encode the last render); ``cpu_per_sim_s_render_30hz``
renders every one of the 30 video frames.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time

import numpy as np
from resight.geometry import T_to_pose, image_msg
from resight.v1 import common_pb2, rover_pb2, sim_pb2

from resight_sim.lockstep import SimConfig, Simulation
from resight_sim.tello.video import H264Encoder, datagrams
from resight_sim.world import World

log = logging.getLogger(__name__)


def _cpu() -> float:
    return time.process_time()


def frame_costs(sim: Simulation, n: int) -> tuple[float, float]:
    """Median CPU ms per rover RGB-D frame and per drone frame (render + encode), both moving."""
    enc = H264Encoder()
    rover, drone = [], []
    for _ in range(n):
        sim.rover.set_wheel_speeds(0.3, 0.25)
        sim.step(1 / 15)
        c = _cpu()
        sim.rover_rgbd()
        rover.append(_cpu() - c)
        c = _cpu()
        enc.encode(sim.drone_image("0"))
        drone.append(_cpu() - c)
    return 1000 * float(np.median(rover)), 1000 * float(np.median(drone))


def cpu_per_sim_s(sim: Simulation, sim_s: float, render_hz: float, drive: bool = True) -> float:
    enc = H264Encoder()
    dt = 1 / 60
    steps = int(round(sim_s / dt))
    frame = None
    render_every = max(1, round(30 / render_hz))
    c0 = _cpu()
    for k in range(steps):
        sim.rover.set_wheel_speeds(0.25 if drive else 0.0, 0.3 if drive else 0.0)
        sim.step(dt)
        if k % 4 == 0:  # rover RGB-D, 15 Hz
            rgb, depth, _ = sim.rover_rgbd()
            mm = np.clip(np.round(depth * 1000), 0, 65535).astype(np.uint16)
            rover_pb2.RgbdFrame(
                color=image_msg(rgb, "rgb8"),
                depth=image_msg(mm, "16UC1"),
                intrinsics=sim.rover_intrinsics,
                depth_scale=1000.0,
            ).SerializeToString()
        if k % 2 == 0:  # drone video 30 fps, truth 30 Hz
            if frame is None or (k // 2) % render_every == 0:
                frame = sim.drone_image("0")
            datagrams(enc.encode(frame))
            for name, T in sim.truth().items():
                sim_pb2.TruthPose(
                    header=common_pb2.Header(stamp_ns=k), vehicle_id=name, T_world_body=T_to_pose(T)
                ).SerializeToString()
        if k % 6 == 0:  # Tello state 10 Hz
            sim.drone_state_string("0").encode("ascii")
        if k % 3 == 0:  # UGV feedback 20 Hz
            rv = sim.rover
            json.dumps(
                {
                    "T": 1001,
                    "L": rv.v_left,
                    "R": rv.v_right,
                    "odl": rv.odometer_left_m,
                    "odr": rv.odometer_right_m,
                    "r": 0.0,
                    "p": 0.0,
                    "y": rv.yaw,
                    "v": rv.battery_v,
                }
            )
    return (_cpu() - c0) / sim_s


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sim-s", type=float, default=6.0, help="simulated seconds per rate measurement")
    parser.add_argument("--frames", type=int, default=12, help="frames per ms-per-frame measurement")
    parser.add_argument("--render-hz", type=float, default=15.0, help="fresh drone renders per second")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    world = World.load(None, args.seed)
    sim = Simulation(SimConfig(seed=args.seed), world=world)
    sim.drone_run("0", "command")
    sim.drone_run("0", "takeoff")
    sim.drone_send("0", "rc 0 30 0 20")  # keep the drone moving (camera views change)
    sim.drone_image("0")
    sim.rover_rgbd()  # warm-up (numba, caches)
    rover_ms, drone_ms = frame_costs(sim, args.frames)
    cpu = cpu_per_sim_s(sim, args.sim_s, args.render_hz)
    cpu30 = cpu_per_sim_s(sim, args.sim_s, 30.0)
    sim.rover.set_wheel_speeds(0.0, 0.0)
    for _ in range(60):
        sim.step(1 / 30)  # let the rover come to rest
    parked = cpu_per_sim_s(sim, args.sim_s, args.render_hz, drive=False)
    out = {
        "rover_frame_ms": round(rover_ms, 1),
        "drone_frame_ms": round(drone_ms, 1),
        "cpu_per_sim_s": round(cpu, 3),
        "cpu_per_sim_s_render_30hz": round(cpu30, 3),
        "cpu_per_sim_s_rover_parked": round(parked, 3),
        "drone_render_hz": args.render_hz,
        "sim_s": args.sim_s,
        "cpu_ms_are": "process CPU time, all threads",
    }
    if args.json:
        print(json.dumps(out))  # noqa: T201 (CLI output)
    else:
        for k, v in out.items():
            print(f"{k}: {v}")  # noqa: T201 (CLI output)
    return 0
