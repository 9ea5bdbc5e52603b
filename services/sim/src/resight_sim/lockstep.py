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
from resight import vehicles
from resight.geometry import intrinsics, intrinsics_from_hfov, make_T, rot_z
from resight.v1 import common_pb2

from resight_sim import bodies, props
from resight_sim.camera import DroneCamera, DroneCameraConfig, i420_to_rgb
from resight_sim.conditions import Conditions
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
    """The ideal pinhole of the 82.6° diagonal field of view (the drone camera with ``CAMERA_LENS=off``)."""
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
    camera: DroneCameraConfig | None = None  # the drone cameras; None = the RESIGHT_SIM_CAMERA_* settings
    board: props.BoardSpec | None = None  # a calibration board prop (placed with Simulation.place_board)
    board_T_world: F64 | None = None  # where; None = 1 m ahead of the rover's start, at hover height
    # the harder world (resight_sim.conditions): world changes and flight conditions with their strengths;
    # None = the RESIGHT_SIM_* settings (LIGHTING, FURNITURE, HOVER_DRIFT, GUSTS, GROUND_EFFECT, BATTERY_SAG)
    conditions: Conditions | None = None


class Simulation:
    """The world, one rover and ``config.drones`` drones (drone "0" seated on the rover's deck)."""

    def __init__(self, config: SimConfig | None = None, world: World | None = None) -> None:
        self.config = config = config or SimConfig()
        if config.drones < 0:
            raise ValueError(f"drones must be >= 0, got {config.drones}")
        need = world is None or config.camera is None or config.conditions is None
        settings = SimSettings() if need else None
        conds = config.conditions if config.conditions is not None else (settings or SimSettings()).conditions()
        self.conditions = conds
        if world is None:
            assert settings is not None
            renderer = config.renderer or settings.renderer
            world = World.load(config.scene, config.seed, renderer, conds.world)
        else:
            world.revert_changes()  # a shared world: as the rover maps it
        self.world = world
        self.t_s = 0.0
        cam = config.camera if config.camera is not None else (settings or SimSettings()).drone_camera()
        self.rover_intrinsics = rover_intrinsics()
        # the drone cameras' true intrinsics and distortion (what a perfect calibration would give)
        self._cameras: dict[str, DroneCamera] = {}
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
                conds.flight,
                np.random.default_rng([config.seed, 50 + i]),
            )
            if i == 0:
                d.seat_on(self.rover.name, bodies.T_base_seat())
            else:
                # a spare drone waits on the floor at its waiting place (resight.vehicles.wait_place: where
                # the pre-flight from the floor sees the mapped room), given in the rover's start frame; one
                # without a waiting place behind the rover, 40 cm apart
                c, s = math.cos(yaw), math.sin(yaw)
                wait = vehicles.wait_place(did)
                bx, by, byaw = wait if wait is not None else (-0.6, 0.4 * (i - (config.drones) / 2), 0.0)
                d.place(x + c * bx - s * by, y + s * bx + c * by, 0.0, yaw + byaw)
            self._drones[did] = d
            self._cameras[did] = DroneCamera(cam, np.random.default_rng([config.seed, 30 + i]))
        self.drone_camera_model = cam.lens
        self.drone_intrinsics = cam.lens.intrinsics()
        mine = {self.rover.name} | {d.name for d in self._drones.values()} | set(self.world.prop_names())
        if config.board is not None:
            if props.BOARD_BODY not in self.world.body_names():
                self.world.add_body(props.BOARD_BODY, props.board_quads(config.board))
            x, y, yaw = config.rover_start
            T_board = config.board_T_world
            if T_board is None:
                ahead = (x + 1.6 * math.cos(yaw), y + 1.6 * math.sin(yaw), 0.9)
                T_board = props.facing(ahead, yaw)
            self.world.set_body_pose(props.BOARD_BODY, T_board)
            mine.add(props.BOARD_BODY)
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
        if not self.world.changed and self.world.changes.any and t >= self.world.changes.change_at_s:
            self.world.apply_changes()  # the rover has mapped: the lamp goes off, furniture moves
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

    def drone_camera(self, drone_id: str | int) -> DroneCamera:
        """A drone's camera (lens and sensor state, ``resight_sim.camera``)."""
        self.drone(drone_id)
        return self._cameras[str(drone_id)]

    def place_board(self, T_world_board: F64 | None) -> None:
        """Move the calibration board (``SimConfig.board``) to a pose; None hides it."""
        if self.config.board is None:
            raise ValueError("this simulation has no calibration board (SimConfig.board)")
        self.world.set_body_pose(props.BOARD_BODY, T_world_board)

    def board_views(
        self, drone_id: str | int, n: int, seed: int, at: tuple[float, float, float, float] = (1.0, 0.0, 0.8, 0.0)
    ) -> list[tuple[U8, F64]]:
        """A calibration session: the drone held still at ``at`` (x, y, belly z in m, yaw in rad) and the
        board (``SimConfig.board``) shown to its camera at ``n`` seeded poses (``props.board_poses_in_camera``:
        whole board in view, tilted, near the centre and the corners). Each: the camera's picture
        (``drone_image``, the lens and sensor included) and the true ``T_camera_board``."""
        board = self.config.board
        if board is None:
            raise ValueError("this simulation has no calibration board (SimConfig.board)")
        d = self.drone(drone_id)
        d.place(*at)
        self._sync_world()
        model = self.drone_camera(drone_id).model
        poses = props.board_poses_in_camera(
            board, model.project, model.width, model.height, n, np.random.default_rng(seed)
        )
        out = []
        T_world_camera = d.T_world_camera
        for T_camera_board in poses:
            self.place_board(T_world_camera @ T_camera_board)
            out.append((self.drone_image(drone_id), T_camera_board))
        return out

    def drone_image(self, drone_id: str | int, snapshot: Snapshot | None = None, scale: float = 1.0) -> U8:
        """The drone's forward camera, RGB (720 x 960 x 3 at scale 1): its lens and sensor
        (``resight_sim.camera``) applied to the world's picture, as the video decoder hands it over
        (``drone_video_frame`` converted to RGB). ``scale`` renders the same camera at a lower resolution."""
        cam = self.drone_camera(drone_id)
        if cam.identity:
            d = self.drone(drone_id)
            T, poses = snapshot or self.drone_snapshot(drone_id)
            return self.world.render_rgb(T, cam.maps(scale).render, exclude=(d.name,), poses=poses)
        return i420_to_rgb(self.drone_video_frame(drone_id, snapshot, scale))

    def drone_video_frame(self, drone_id: str | int, snapshot: Snapshot | None = None, scale: float = 1.0) -> U8:
        """The drone camera's picture as YUV 4:2:0 planes for the H.264 encoder ((3 x 720 / 2) x 960:
        Y, U, V): the world drawn as a pinhole a little wider than the lens, then bent by the lens and
        exposed by the sensor (``DroneCamera.process``)."""
        d = self.drone(drone_id)
        cam = self._cameras[d.drone_id]
        T, poses = snapshot or self.drone_snapshot(drone_id)
        planes = self.world.render_i420(T, cam.maps(scale).render, exclude=(d.name,), poses=poses)
        if cam.identity:
            return planes
        cam.observe(self.t_s, T[:3, :3])
        return cam.process(planes, scale)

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
