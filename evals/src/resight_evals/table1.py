"""Table I of the paper in the lock-step simulator (``resight eval table1 --runs N --json``).

Each movement starts from a take-off with the rover's 3-D points: the rover's RGB-D frame becomes a
point map (``resight.render.PointMap``), rendered at the seat camera pose with the drone's intrinsics
(the hand-over); the drone takes off, performs one action, and we compare, against the simulator's
truth, the single action's

- ``raw_pct``: command-only odometry (the action as commanded), and
- ``fused_pct``: the tracker's estimate (VO on the drone's frames + Kalman filter; the rover's
  detection joins when it sees the drone),

each as |error| / |commanded amount| × 100 (distance for translations, angle for rotations),
averaged over the runs. The tracker never reads the truth; only this scorer does.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from resight import geometry

log = logging.getLogger(__name__)

F64 = npt.NDArray[np.float64]

# (name, paper %, SDK text, body displacement m, yaw rad)
MOVEMENTS: list[tuple[str, float, str, tuple[float, float, float], float]] = [
    ("Move Forward 0.5 meter", 15.2, "forward 50", (0.5, 0.0, 0.0), 0.0),
    ("Move Forward 1 meter", 14.7, "forward 100", (1.0, 0.0, 0.0), 0.0),
    ("Move Backward 0.5 meter", 15.3, "back 50", (-0.5, 0.0, 0.0), 0.0),
    ("Move Backward 1 meter", 13.8, "back 100", (-1.0, 0.0, 0.0), 0.0),
    ("Move Left 0.5 meter", 12.1, "left 50", (0.0, 0.5, 0.0), 0.0),
    ("Move Left 1 meter", 11.3, "left 100", (0.0, 1.0, 0.0), 0.0),
    ("Move Right 0.5 meter", 13.2, "right 50", (0.0, -0.5, 0.0), 0.0),
    ("Move Right 1 meter", 11.3, "right 100", (0.0, -1.0, 0.0), 0.0),
    ("Move Rotate 30 degrees", 9.2, "ccw 30", (0.0, 0.0, 0.0), math.radians(30)),
    ("Move Rotate 45 degrees", 7.9, "ccw 45", (0.0, 0.0, 0.0), math.radians(45)),
    ("Move Rotate 90 degrees", 8.6, "ccw 90", (0.0, 0.0, 0.0), math.radians(90)),
    ("Move Rotate -30 degrees", 8.9, "cw 30", (0.0, 0.0, 0.0), math.radians(-30)),
    ("Move Rotate -45 degrees", 8.4, "cw 45", (0.0, 0.0, 0.0), math.radians(-45)),
    ("Move Rotate -90 degrees", 9.5, "cw 90", (0.0, 0.0, 0.0), math.radians(-90)),
]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", type=int, default=1, help="repetitions of each movement (paper: 5)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-anchor", action="store_true", help="VO without the map-anchored pose")
    parser.add_argument("--fps", type=float, default=10.0, help="drone frames per second fed to the tracker")
    parser.add_argument("--only", default="", help="comma-separated movement indices (0-13) to run")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


@dataclass
class Outcome:
    raw_pct: float
    fused_pct: float
    vo_frames: int
    frames: int


class Flight:
    """One lock-step simulation with a tracker fed at ``fps``."""

    def __init__(self, seed: int, fps: float, scale: float = 0.5, anchor: bool = True) -> None:
        from resight_sim.lockstep import SimConfig, Simulation
        from resight_tracker.core import DroneTracker
        from resight_tracker.settings import TrackerSettings

        self.sim: Any = Simulation(SimConfig(seed=seed, drones=1))
        self.drone_id = "0"
        self.fps = fps
        self.t_s = 0.0
        self.frames = 0
        self.vo_frames = 0
        self.anchor = anchor
        settings = TrackerSettings()
        i = self.sim.drone_intrinsics
        # the drone camera rendered directly at the VO's working resolution (as the mission harness)
        self.intr = geometry.scaled_intrinsics(i, scale)
        self.tracker = DroneTracker(geometry.K_of(self.intr), settings.camera_in_body_m, seed=seed)
        self.settings = settings

    def image(self) -> npt.NDArray[np.uint8]:
        d = self.sim.drone(self.drone_id)
        rgb, _ = self.sim.world.render(d.T_world_camera, self.intr, exclude=(d.name,))
        return np.asarray(rgb, dtype=np.uint8)

    def handover(self) -> int:
        from resight.render import PointMap, render

        rover = self.sim.rover_rgbd()
        rgb, depth, T_wc_rover = _rover_tuple(rover)
        pm = PointMap.from_rgbd(rgb, depth, self.sim.rover_intrinsics, T_wc_rover)
        from resight import vehicles

        # the seated drone's camera (its nominal seat, paper IV.A), seen from where the rover thinks it is
        T_world_base = T_wc_rover @ np.linalg.inv(vehicles.T_base_camera())
        T_wc_drone = T_world_base @ vehicles.T_base_seat() @ vehicles.T_body_camera(self.settings.camera_in_body_m)
        view = render(pm, T_wc_drone, self.intr)
        intr = self.intr
        self.tracker.depth_provider = lambda T: render(pm, T, intr, want={"depth"}).depth_m
        if self.anchor:

            def rendered(T: F64) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32]]:
                v = render(pm, T, intr, want={"color", "depth"})
                return v.color, v.depth_m

            self.tracker.render_provider = rendered
        T_wb = T_wc_drone @ self.tracker.T_camera_body
        return self.tracker.handover(0.0, self.image(), T_wb, view.depth_m)

    def run(self, text: str, displacement: tuple[float, float, float], yaw: float) -> None:
        """Send one SDK command in lock-step, feeding the tracker a frame every 1/fps s."""
        from resight_drone_link import tello_text

        self.tracker.command(self.sim.t_s, displacement, yaw)
        dt = 1.0 / 30.0
        every = max(1, round(30.0 / self.fps))
        steps = [0]

        def on_step(sim: Any) -> None:
            steps[0] += 1
            if steps[0] % every:
                return
            st = tello_text.parse_state(sim.drone_state_string(self.drone_id).encode("ascii"))
            self.tracker.set_attitude(st.roll_rad, st.pitch_rad)
            est = self.tracker.on_drone_frame(sim.t_s, self.image())
            self.frames += 1
            self.vo_frames += int(est.vo_used)

        reply = self.sim.drone_run(self.drone_id, text, dt, on_step)
        self.tracker.motion_done()
        if str(reply).strip().lower() != "ok":
            raise RuntimeError(f"simulated drone answered {reply!r} to {text!r}")

    def truth(self) -> F64:
        return np.asarray(self.sim.drone(self.drone_id).T_world_body, dtype=np.float64)


def _rover_tuple(rover: Any) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32], F64]:
    if isinstance(rover, tuple):
        rgb, depth, T = rover[:3]
    else:
        rgb, depth, T = rover.rgb, rover.depth_m, rover.T_world_camera
    return np.asarray(rgb, np.uint8), np.asarray(depth, np.float32), np.asarray(T, np.float64)


def one(index: int, seed: int, fps: float, anchor: bool = True) -> Outcome:
    name, _paper, text, disp, yaw = MOVEMENTS[index]
    f = Flight(seed, fps, anchor=anchor)
    n3d = f.handover()
    log.info("%s (seed %d): hand-over with %d 3-D features", name, seed, n3d)
    r = f.sim.drone_run(f.drone_id, "command")
    if r.strip().lower() != "ok":
        raise RuntimeError(f"simulated drone answered {r!r} to 'command'")
    f.run("takeoff", (0.0, 0.0, f.settings.takeoff_height_m), 0.0)
    T0 = f.truth()
    est0 = f.tracker.filter.position.copy() if f.tracker.filter else np.zeros(3)
    yaw_est0 = f.tracker.filter.yaw if f.tracker.filter else 0.0
    f.run(text, disp, yaw)
    T1 = f.truth()
    assert f.tracker.filter is not None
    est1, yaw_est1 = f.tracker.filter.position, f.tracker.filter.yaw
    if yaw == 0.0:
        c, s = math.cos(geometry.yaw_of(T0)), math.sin(geometry.yaw_of(T0))
        d = np.asarray(disp)
        cmd_world = np.array([c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]])
        true_world = T1[:3, 3] - T0[:3, 3]
        amount = float(np.linalg.norm(d))
        raw = float(np.linalg.norm(cmd_world - true_world)) / amount * 100
        fused = float(np.linalg.norm((est1 - est0) - true_world)) / amount * 100
    else:
        true_dyaw = geometry.wrap_angle(geometry.yaw_of(T1) - geometry.yaw_of(T0))
        raw = abs(geometry.wrap_angle(yaw - true_dyaw)) / abs(yaw) * 100
        fused = abs(geometry.wrap_angle((yaw_est1 - yaw_est0) - true_dyaw)) / abs(yaw) * 100
    return Outcome(raw, fused, f.vo_frames, f.frames)


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        import resight_sim.lockstep  # noqa: F401
    except ModuleNotFoundError:
        log.error("resight eval table1 needs the simulator's lock-step API (resight_sim.lockstep)")
        return 2
    idx = [int(i) for i in args.only.split(",") if i.strip()] if args.only else list(range(len(MOVEMENTS)))
    t0 = time.monotonic()
    movements = []
    for i in idx:
        name, paper, *_ = MOVEMENTS[i]
        outs = [one(i, args.seed + 1000 * r + i, args.fps, not args.no_anchor) for r in range(args.runs)]
        movements.append(
            {
                "name": name,
                "paper_pct": paper,
                "raw_pct": round(float(np.mean([o.raw_pct for o in outs])), 2),
                "fused_pct": round(float(np.mean([o.fused_pct for o in outs])), 2),
                "fused_max_pct": round(float(np.max([o.fused_pct for o in outs])), 2),
                "vo_frame_ratio": round(float(np.mean([o.vo_frames / max(1, o.frames) for o in outs])), 3),
            }
        )
        log.info("%s: raw %.1f %%, fused %.1f %%", name, movements[-1]["raw_pct"], movements[-1]["fused_pct"])
    out = {
        "movements": movements,
        "runs": args.runs,
        "fps": args.fps,
        "anchor": not args.no_anchor,
        "fused_max_pct": max(float(str(m["fused_pct"])) for m in movements) if movements else None,
        "aim_fused_pct": 3.0,
        "elapsed_s": round(time.monotonic() - t0, 1),
    }
    if args.json:
        print(json.dumps(out))  # noqa: T201 (the command's one JSON object)
    else:
        for m in movements:
            line = f"{m['name']:<26} paper {m['paper_pct']:5.1f} %  raw {m['raw_pct']:5.1f} %"
            line += f"  fused {m['fused_pct']:5.1f} %"
            print(line)  # noqa: T201
    return 0
