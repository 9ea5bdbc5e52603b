"""resight bench sim: the CPU seconds the simulator spends per simulated second with its cameras at
native resolution and full rate, and the cost of each frame.

The default run (``cpu_per_sim_s``) is the service's configuration: the rover's 640 x 480 RGB-D at
30 Hz (render, depth noise, protobuf encoding), the Tello's 960 x 720 camera rendered for every one
of its 30 video frames per second and H.264-encoded, Tello state 10 Hz, truth 30 Hz, UGV feedback
20 Hz, physics 60 Hz, while the rover drives and the drone flies. ``cpu_per_sim_s_rover_parked`` is
the same with the rover standing (the usual mission phase); ``cpu_per_sim_s_15hz`` the former
defaults (rover 15 Hz, a fresh drone render for every other video frame). Each is the median of
``--repeats`` measurements of ``--sim-s`` simulated seconds (``cpu_per_sim_s_runs``: the default
run's). ``drone_render_ms`` is a video frame's render (YUV 4:2:0, as the emulator asks for it),
``h264_ms`` its encoding alone (``h264_cpu_per_sim_s`` at 30 fps), ``h264_rgb_ms`` the encoding of
an RGB frame (swscale converting it first). Process CPU time: every thread counts, the GL render
thread's and llvmpipe's included.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time

import numpy as np
from resight import malloc
from resight.geometry import T_to_pose, image_msg
from resight.v1 import common_pb2, rover_pb2, sim_pb2

from resight_sim.lockstep import SimConfig, Simulation
from resight_sim.settings import SimSettings
from resight_sim.tello.video import H264Encoder, datagrams
from resight_sim.world import RENDERERS, World

log = logging.getLogger(__name__)


def _cpu() -> float:
    return time.process_time()


def fly(sim: Simulation) -> None:
    """Keep the drone circling at its take-off height, 20 cm/s forward and 90°/s round (its camera
    sweeps the whole room every 4 s, one ``--sim-s``); renewed every simulated second, or the drone
    lands itself after 15 s without a command."""
    sim.drone_send("0", "rc 0 20 0 90")


def frame_costs(sim: Simulation, n: int) -> dict[str, float]:
    """Median CPU ms per rover RGB-D frame, per drone render, per H.264 frame, both moving."""
    enc, enc_rgb = H264Encoder(), H264Encoder()
    rover, render, h264, h264_rgb = [], [], [], []
    for _ in range(n):
        sim.rover.set_wheel_speeds(0.3, 0.25)
        fly(sim)
        sim.step(1 / 15)
        c = _cpu()
        sim.rover_rgbd_mm()  # as the service publishes it
        rover.append(_cpu() - c)
        c = _cpu()
        frame = sim.drone_video_frame("0")  # as the Tello emulator renders it: YUV 4:2:0 for the encoder
        render.append(_cpu() - c)
        c = _cpu()
        enc.encode(frame)
        h264.append(_cpu() - c)
        rgb = sim.drone_image("0")
        c = _cpu()
        enc_rgb.encode(rgb)  # what encoding cost when the renderer gave RGB (swscale converts it)
        h264_rgb.append(_cpu() - c)
    ms = {
        k: 1000 * float(np.median(v))
        for k, v in (("rover", rover), ("render", render), ("h264", h264), ("h264_rgb", h264_rgb))
    }
    return ms


def cpu_per_sim_s(
    sim: Simulation, sim_s: float, render_hz: float, drive: bool = True, camera_hz: float = 30.0
) -> float:
    enc = H264Encoder()
    dt = 1 / 60
    steps = int(round(sim_s / dt))
    frame = None
    render_every = max(1, round(30 / render_hz))
    camera_every = max(1, round(60 / camera_hz))
    c0 = _cpu()
    for k in range(steps):
        sim.rover.set_wheel_speeds(0.25 if drive else 0.0, 0.3 if drive else 0.0)
        if k % 60 == 0:
            fly(sim)
        sim.step(dt)
        if k % camera_every == 0:  # rover RGB-D
            rgb, mm, _ = sim.rover_rgbd_mm()
            rover_pb2.RgbdFrame(
                color=image_msg(rgb, "rgb8"),
                depth=image_msg(mm, "16UC1"),
                intrinsics=sim.rover_intrinsics,
                depth_scale=1000.0,
            ).SerializeToString()
        if k % 2 == 0:  # drone video 30 fps, truth 30 Hz
            if frame is None or (k // 2) % render_every == 0:
                frame = sim.drone_video_frame("0")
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
    parser.add_argument("--sim-s", type=float, default=4.0, help="simulated seconds per rate measurement")
    parser.add_argument("--repeats", type=int, default=3, help="measurements per rate figure (the median is reported)")
    parser.add_argument("--frames", type=int, default=12, help="frames per ms-per-frame measurement")
    parser.add_argument("--camera-hz", type=float, default=30.0, help="rover RGB-D frames per second")
    parser.add_argument(
        "--render-hz", type=float, default=30.0, help="fresh drone renders per second (of 30 video fps)"
    )
    parser.add_argument(
        "--renderer", choices=RENDERERS, default=None, help="cameras (default RESIGHT_SIM_RENDERER, gl)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    malloc.keep_frames_in_heap()  # as the service's process runs (resight.runtime)
    world = World.load(None, args.seed, args.renderer or SimSettings().renderer)
    sim = Simulation(SimConfig(seed=args.seed), world=world)
    sim.drone_run("0", "command")
    sim.drone_run("0", "takeoff")
    fly(sim)
    sim.drone_image("0")
    sim.rover_rgbd()  # warm-up (numba, shaders, caches)
    ms = frame_costs(sim, args.frames)
    cpu, old, parked = [], [], []
    for _ in range(args.repeats):  # in turn, so that a slow spell of a shared machine hits both
        cpu.append(cpu_per_sim_s(sim, args.sim_s, args.render_hz, camera_hz=args.camera_hz))
        old.append(cpu_per_sim_s(sim, args.sim_s, 15.0, camera_hz=15.0))
    sim.rover.set_wheel_speeds(0.0, 0.0)
    for _ in range(60):
        sim.step(1 / 30)  # let the rover come to rest
    for _ in range(args.repeats):
        parked.append(cpu_per_sim_s(sim, args.sim_s, args.render_hz, drive=False, camera_hz=args.camera_hz))
    out = {
        "cpu_per_sim_s": round(float(np.median(cpu)), 3),
        "cpu_per_sim_s_rover_parked": round(float(np.median(parked)), 3),
        "cpu_per_sim_s_15hz": round(float(np.median(old)), 3),
        "cpu_per_sim_s_runs": [round(c, 3) for c in cpu],
        "rover_frame_ms": round(ms["rover"], 1),
        "drone_render_ms": round(ms["render"], 1),
        "h264_ms": round(ms["h264"], 1),
        "h264_cpu_per_sim_s": round(30 * ms["h264"] / 1000, 3),
        "h264_rgb_ms": round(ms["h264_rgb"], 1),
        "drone_frame_ms": round(ms["render"] + ms["h264"], 1),
        "camera_hz": args.camera_hz,
        "drone_render_hz": args.render_hz,
        "renderer": world.renderer,
        "lp_num_threads": os.environ.get("LP_NUM_THREADS", ""),
        "sim_s": args.sim_s,
        "repeats": args.repeats,
        "cpu_ms_are": "process CPU time, all threads",
    }
    if args.json:
        print(json.dumps(out))  # noqa: T201 (CLI output)
    else:
        for k, v in out.items():
            print(f"{k}: {v}")  # noqa: T201 (CLI output)
    return 0
