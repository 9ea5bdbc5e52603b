"""Lock-step simulation: step the world by dt; no sockets, no threads; deterministic for a seed.

The evaluation harness drives this directly; the live ``sim`` service wraps the same object in a
real-time loop behind the real protocols (Tello UDP, UGV serial, Zenoh). Random streams are
separate per component (``default_rng([seed, k])``), so adding a drone does not change the
rover's noise.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt
from resight.geometry import intrinsics, intrinsics_from_hfov, make_T, rot_z
from resight.v1 import common_pb2

from resight_sim import bodies
from resight_sim.drone import DroneModel, DroneParams
from resight_sim.rover import DepthParams, RgbdSensor, RoverModel, RoverParams
from resight_sim.settings import SimSettings
from resight_sim.world import World

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]
U16 = npt.NDArray[np.uint16]

Snapshot = tuple[F64, dict[str, F64 | None]]  # (camera pose, body poses) at one instant

ROVER_HFOV_RAD = math.radians(69.4)  # RealSense-class colour camera
TELLO_DFOV_RAD = math.radians(82.6)  # Tello: 82.6° diagonal


def rover_intrinsics() -> common_pb2.CameraIntrinsics:
    return intrinsics_from_hfov(640, 480, ROVER_HFOV_RAD)


def drone_intrinsics() -> common_pb2.CameraIntrinsics:
    f = math.hypot(960, 720) / 2 / math.tan(TELLO_DFOV_RAD / 2)
    return intrinsics(960, 720, f, f, 479.5, 359.5)


@dataclass
class SimConfig:
    seed: int = 0
    scene: Path | None = None
    drones: int = 1
    rover_start: tuple[float, float, float] = (0.0, 0.0, 0.0)  # x, y (m), yaw (rad)
    rover_id: str = "0"
    renderer: str | None = None  # cameras: "gl" | "raycast"; None = RESIGHT_SIM_RENDERER (default gl)
    rover: RoverParams = field(default_factory=RoverParams)
    depth: DepthParams = field(default_factory=DepthParams)
    drone: DroneParams = field(default_factory=DroneParams)


class Simulation:
    """The world, one rover and ``config.drones`` drones (drone "0" seated on the rover's deck)."""

    def __init__(self, config: SimConfig | None = None, world: World | None = None) -> None:
        self.config = config = config or SimConfig()
        if config.drones < 0:
            raise ValueError(f"drones must be >= 0, got {config.drones}")
        if world is None:
            renderer = config.renderer or SimSettings().renderer
            world = World.load(config.scene, config.seed, renderer)
        self.world = world
        self.t_s = 0.0
        self.rover_intrinsics = rover_intrinsics()
        self.drone_intrinsics = drone_intrinsics()
        self._sensor_rng = np.random.default_rng([config.seed, 1])
        self._rgbd = RgbdSensor(self._sensor_rng, config.depth)
        x, y, yaw = config.rover_start
        self.rover = RoverModel(config.rover_id, x, y, yaw, np.random.default_rng([config.seed, 2]), config.rover)
        self.drone_ids: list[str] = [str(i) for i in range(config.drones)]
        self._drones: dict[str, DroneModel] = {}
        for i, did in enumerate(self.drone_ids):
            d = DroneModel(
                did,
                self.world,
                np.random.default_rng([config.seed, 10 + i]),
                self._vehicle_pose,
                config.drone,
            )
            if i == 0:
                d.seat_on(self.rover.name, bodies.T_base_seat())
            else:
                # spare drones wait on the floor behind the rover, 40 cm apart
                c, s = math.cos(yaw), math.sin(yaw)
                bx, by = -0.6, 0.4 * (i - (config.drones) / 2)
                d.place(x + c * bx - s * by, y + s * bx + c * by, 0.0, yaw)
            self._drones[did] = d
        mine = {self.rover.name} | {d.name for d in self._drones.values()}
        for name in self.world.body_names():
            if name not in mine:
                self.world.set_body_pose(name, None)  # a shared world: hide other runs' vehicles
        self._sync_world()
        for d in self._drones.values():
            d.tof_hit()  # warm-up: loads the compiled ray kernels now, not inside a protocol deadline

    # --- time ---------------------------------------------------------------------------------
    def step(self, dt_s: float) -> None:
        if not (dt_s > 0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be a positive number of seconds, got {dt_s!r}")
        t = self.t_s + dt_s
        self.rover.step(dt_s, t)
        self._sync_world(rover_only=True)
        for d in self._drones.values():
            d.step(dt_s, t)
        self.t_s = t
        self._sync_world()

    def _vehicle_pose(self, name: str) -> F64:
        if name == self.rover.name:
            return self.rover.T_world_base
        raise KeyError(f"no vehicle {name!r}")

    def _sync_world(self, rover_only: bool = False) -> None:
        self.world.set_body_pose(self.rover.name, self.rover.T_world_base)
        if not rover_only:
            for d in self._drones.values():
                self.world.set_body_pose(d.name, d.T_world_body)

    # --- rover --------------------------------------------------------------------------------
    def rgbd_sensor(self, stream: int) -> RgbdSensor:
        """A separate, seeded RGB-D noise stream (for a thread rendering snapshots)."""
        return RgbdSensor(np.random.default_rng([self.config.seed, 1, stream]), self.config.depth)

    def rover_snapshot(self) -> Snapshot:
        """The rover camera's pose and every body's pose now (take it under the runner's lock,
        render it outside: ``rover_rgbd(snapshot, sensor)`` with the thread's own ``RgbdSensor``)."""
        return self.rover.T_world_camera, self.world.body_poses()

    def rover_rgbd(self, snapshot: Snapshot | None = None, sensor: RgbdSensor | None = None) -> tuple[U8, F32, F64]:
        """The rover camera's frame (640 x 480): colour, noisy depth in metres (0 = hole), truth pose."""
        T, poses = snapshot or self.rover_snapshot()
        rgb, depth = self.world.render(T, self.rover_intrinsics, exclude=(self.rover.name,), poses=poses)
        col, dep = (sensor or self._rgbd)(rgb, depth)
        return col, dep, T

    def rover_rgbd_mm(self, snapshot: Snapshot | None = None, sensor: RgbdSensor | None = None) -> tuple[U8, U16, F64]:
        """``rover_rgbd`` with the depth in millimetres (uint16, 0 = hole), as ``RgbdFrame`` carries it."""
        T, poses = snapshot or self.rover_snapshot()
        rgb, depth = self.world.render(T, self.rover_intrinsics, exclude=(self.rover.name,), poses=poses)
        col, mm = (sensor or self._rgbd).frame_mm(rgb, depth)
        return col, mm, T

    def rover_rgbd_truth(self) -> tuple[U8, F32, F64]:
        """Noise-free colour and depth of the rover camera and its pose."""
        T = self.rover.T_world_camera
        rgb, depth = self.world.render(T, self.rover_intrinsics, exclude=(self.rover.name,))
        return rgb, depth, T

    # --- drones -------------------------------------------------------------------------------
    def drone(self, drone_id: str | int) -> DroneModel:
        try:
            return self._drones[str(drone_id)]
        except KeyError:
            raise KeyError(f"no drone {drone_id!r} (drones: {', '.join(self.drone_ids) or 'none'})") from None

    def seat_by_hand(
        self,
        drone_id: str | int,
        seed: int,
        sigma_m: float = 0.012,
        sigma_rad: float = math.radians(1.5),
        dt_s: float = 1 / 15,
    ) -> F64:
        """Scenario set-up (paper IV.A): a person seats the drone near, not exactly at, its nominal
        seat — x, y ~ N(0, ``sigma_m``), yaw ~ N(0, ``sigma_rad``) from ``default_rng([seed, 99,
        drone])`` — then the world steps once by ``dt_s``. The one placement the lock-step evaluation
        and the live simulator's reset both use. Returns the seat pose in the rover base frame."""
        d = self.drone(drone_id)
        if not d.drone_id.isdigit():
            raise ValueError(f"seat_by_hand needs a numeric drone id, got {d.drone_id!r}")
        if seed < 0:
            raise ValueError(f"seed must be >= 0, got {seed}")
        rng = np.random.default_rng([seed, 99, int(d.drone_id)])
        dx, dy = rng.normal(0.0, sigma_m, 2)
        dyaw = float(rng.normal(0.0, sigma_rad))
        T: F64 = bodies.T_base_seat() @ make_T(rot_z(dyaw), (dx, dy, 0.0))
        d.seat_on(self.rover.name, T)
        self.step(dt_s)
        return T

    def drone_snapshot(self, drone_id: str | int) -> Snapshot:
        return self.drone(drone_id).T_world_camera, self.world.body_poses()

    def drone_image(self, drone_id: str | int, snapshot: Snapshot | None = None) -> U8:
        """The drone's forward camera, 720 x 960 x 3 RGB (Tello field of view)."""
        d = self.drone(drone_id)
        T, poses = snapshot or self.drone_snapshot(drone_id)
        return self.world.render_rgb(T, self.drone_intrinsics, exclude=(d.name,), poses=poses)

    def drone_video_frame(self, drone_id: str | int, snapshot: Snapshot | None = None) -> U8:
        """``drone_image`` as YUV 4:2:0 planes for the H.264 encoder ((3 x 720 / 2) x 960: Y, U, V)."""
        d = self.drone(drone_id)
        T, poses = snapshot or self.drone_snapshot(drone_id)
        return self.world.render_i420(T, self.drone_intrinsics, exclude=(d.name,), poses=poses)

    def drone_send(self, drone_id: str | int, text: str) -> str | None:
        """A Tello SDK command: the immediate reply (reads, errors), or None while a manoeuvre
        runs (then ``drone_reply``) and for commands the firmware never answers."""
        return self.drone(drone_id).send(text)

    def drone_reply(self, drone_id: str | int) -> str | None:
        """``ok`` once a manoeuvre has ended (returned once, then cleared)."""
        return self.drone(drone_id).pop_reply()

    def drone_run(
        self,
        drone_id: str | int,
        text: str,
        dt_s: float = 1 / 30,
        on_step: Callable[[Simulation], None] | None = None,
        timeout_s: float = 120.0,
    ) -> str:
        """Send a command and step until its reply; "" for a command that is never answered."""
        d = self.drone(drone_id)
        r = d.send(text)
        if r is not None:
            return r
        if not d.awaiting_reply:
            return ""
        t_end = self.t_s + timeout_s
        while self.t_s < t_end:
            self.step(dt_s)
            if on_step is not None:
                on_step(self)
            r = d.pop_reply()
            if r is not None:
                return r
        raise TimeoutError(f"drone {drone_id}: no reply to {text!r} within {timeout_s} simulated s")

    def drone_state_string(self, drone_id: str | int) -> str:
        return self.drone(drone_id).state_string()

    # --- truth --------------------------------------------------------------------------------
    def truth(self) -> dict[str, F64]:
        """Every vehicle's T_world_body: {"rover/0": ..., "drone/0": ...}."""
        out = {self.rover.name: self.rover.T_world_base}
        for d in self._drones.values():
            out[d.name] = d.T_world_body
        return out
