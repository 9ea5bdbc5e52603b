"""The ``sim`` service: the world in real time behind the real protocols.

- the rover base (Waveshare UGV JSON) on a pseudo-terminal linked at ``rover_serial_link``, or on a
  TCP port (``RESIGHT_SIM_SERIAL_LINK=tcp``);
- one Tello SDK emulator per drone on 127.0.0.(1+i):``tello_port``;
- the rover's raw camera as ``resight.v1.RgbdFrame`` on ``keys.sim_camera(rover_id)`` at
  ``camera_hz`` (depth 16UC1, depth_scale 1000);
- truth ``resight.v1.TruthPose`` on ``keys.sim_truth(kind, id)`` at ``truth_hz``. Truth nowhere else;
- queryable ``keys.sim_control()`` (SimControl → SimControlAck): ``KIND_RESET`` rebuilds the world for a
  seed exactly as the lock-step evaluation builds it (drone "0" seated by hand) and swaps it in while
  every endpoint keeps running. Stamps keep counting forward across a reset.
"""

from __future__ import annotations

import ipaddress
import logging
import threading
import time

import numpy as np
from resight import paths
from resight.bus import keys
from resight.bus.node import Node
from resight.geometry import T_to_pose, image_msg, vec3
from resight.v1 import common_pb2, rover_pb2, sim_pb2

from resight_sim import props
from resight_sim.lockstep import SimConfig, Simulation, Snapshot
from resight_sim.realtime import RealtimeRunner
from resight_sim.rover import RgbdSensor
from resight_sim.settings import SimSettings
from resight_sim.tello.emulator import TelloEmulator
from resight_sim.ugv import TcpLink, UgvBase

log = logging.getLogger(__name__)


def drone_host(base: str, index: int) -> str:
    return str(ipaddress.ip_address(base) + index)


def build_world(settings: SimSettings, seed: int, seat_by_hand: bool) -> Simulation:
    """The world of ``seed``, as the lock-step evaluation builds it (optionally with drone "0" seated
    by hand with the seed's placement error)."""
    cfg = SimConfig(
        seed=seed,
        scene=settings.scene,
        drones=settings.drones,
        rover_id=settings.rover_id,
        renderer=settings.renderer,
        camera=settings.drone_camera(),
        board=props.parse_board(settings.calibration_board) if settings.calibration_board else None,
        conditions=settings.conditions(),
    )
    sim = Simulation(cfg)
    if seat_by_hand and sim.drone_ids:
        sim.seat_by_hand("0", seed)
    return sim


class SimService:
    def __init__(self, node: Node, settings: SimSettings) -> None:
        self.node = node
        self.s = settings
        self.runner = RealtimeRunner(build_world(settings, settings.seed, settings.seat_by_hand), settings.time_scale)
        self.seed = settings.seed
        self.t0_ns = time.time_ns() - int(self.sim.t_s * 1e9)  # stamp = t0_ns + simulated time
        self.resets = 0
        self._reset_lock = threading.Lock()  # one reset at a time
        self._seq = 0
        self._stop = threading.Event()
        self._cam_thread = threading.Thread(target=self._camera_loop, name="sim-camera", daemon=True)
        self._sensor = self.sim.rgbd_sensor(77)
        self.ugv: UgvBase | None = None
        self.emulators: list[TelloEmulator] = []
        self._cam_pub = node.publisher(keys.sim_camera(settings.rover_id), rover_pb2.RgbdFrame)
        self._truth_pubs = {
            self.sim.rover.name: node.publisher(keys.sim_truth("rover", settings.rover_id), sim_pb2.TruthPose)
        }
        for did in self.sim.drone_ids:
            self._truth_pubs[f"drone/{did}"] = node.publisher(keys.sim_truth("drone", did), sim_pb2.TruthPose)

    @property
    def sim(self) -> Simulation:
        """The current world (replaced by a reset: read it again, under ``runner.lock``, each time)."""
        return self.runner.sim

    def _stamp(self, sim: Simulation) -> int:
        return self.t0_ns + int(sim.t_s * 1e9)

    def start(self) -> None:
        s = self.s
        if s.serial:
            if s.serial_link == "tcp":
                self.ugv = UgvBase(self.runner, feedback_hz=s.ugv_hz, serial=TcpLink(s.serial_host, s.serial_tcp_port))
            else:
                self.ugv = UgvBase(self.runner, paths.rover_serial_link(s.rover_id), s.ugv_hz)
            self.ugv.start()
        for i, did in enumerate(self.sim.drone_ids):
            emu = TelloEmulator(
                self.runner,
                did,
                drone_host(s.tello_host, i),
                s.tello_port,
                s.state_hz,
                s.video_fps,
                s.drone_render_hz,
            )
            emu.start()
            self.emulators.append(emu)
        self.runner.every("truth", 1.0 / s.truth_hz, self._publish_truth)
        self.node.queryable(keys.sim_control(), sim_pb2.SimControl, self._on_control, capacity=8)
        self.runner.start()
        self._cam_thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._cam_thread.is_alive():
            self._cam_thread.join(timeout=5.0)
        self.runner.close()
        for e in self.emulators:
            e.close()
        if self.ugv is not None:
            self.ugv.close()

    def _camera_loop(self) -> None:
        """Render the rover camera at ``camera_hz`` of simulated time, outside the world's lock
        (from a pose snapshot), so rendering never stalls physics or the truth stream. After a
        reset the next frame is of the new world, at once."""
        period = 1.0 / self.s.camera_hz
        gen = self.runner.generation
        next_t = self.sim.t_s
        while self.runner.wait_sim_time(next_t, self._stop, gen):
            with self.runner.lock:
                sim, sensor = self.runner.sim, self._sensor
                if self.runner.generation != gen:
                    gen, next_t = self.runner.generation, sim.t_s
                snap = sim.rover_snapshot()
                t_s = sim.t_s
                stamp_ns = self._stamp(sim)
            next_t = max(next_t + period, t_s)
            try:
                self._publish_camera(sim, snap, sensor, stamp_ns)
            except Exception as exc:  # keep the stream alive; one bad frame is logged, not fatal
                log.error("rover camera frame lost: %s", exc)

    def _publish_camera(self, sim: Simulation, snap: Snapshot, sensor: RgbdSensor, stamp_ns: int) -> None:
        rgb, depth_mm, _ = sim.rover_rgbd_mm(snap, sensor)
        self._seq += 1
        rid = self.s.rover_id
        msg = rover_pb2.RgbdFrame(
            header=common_pb2.Header(stamp_ns=stamp_ns, frame_id=f"rover/{rid}/camera"),
            rover_id=rid,
            seq=self._seq,
            intrinsics=sim.rover_intrinsics,
            color=image_msg(rgb, "rgb8"),
            depth=image_msg(depth_mm, "16UC1"),
            depth_scale=1000.0,
        )
        self._cam_pub.put(msg)

    def _publish_truth(self, sim: Simulation) -> None:
        stamp = self._stamp(sim)
        rv = sim.rover
        yaw = rv.yaw
        self._truth_pubs[rv.name].put(
            sim_pb2.TruthPose(
                header=common_pb2.Header(stamp_ns=stamp, frame_id="world"),
                vehicle_id=rv.rover_id,
                T_world_body=T_to_pose(rv.T_world_base),
                velocity_mps=vec3((rv.velocity_mps * np.cos(yaw), rv.velocity_mps * np.sin(yaw), 0.0)),
                T_world_camera=T_to_pose(rv.T_world_camera),
            )
        )
        for did in sim.drone_ids:
            d = sim.drone(did)
            self._truth_pubs[d.name].put(
                sim_pb2.TruthPose(
                    header=common_pb2.Header(stamp_ns=stamp, frame_id="world"),
                    vehicle_id=did,
                    T_world_body=T_to_pose(d.T_world_body),
                    velocity_mps=vec3(d.vel),
                    T_world_camera=T_to_pose(d.T_world_camera),
                    flying=d.flying,
                )
            )

    # --- control ------------------------------------------------------------------------------
    def _on_control(self, req: sim_pb2.SimControl, _key: str) -> sim_pb2.SimControlAck:
        ack = sim_pb2.SimControlAck(request_id=req.request_id)
        if req.kind != sim_pb2.SimControl.KIND_RESET:
            known = req.kind in sim_pb2.SimControl.Kind.values()
            name = sim_pb2.SimControl.Kind.Name(req.kind) if known else str(int(req.kind))
            ack.error = f"unsupported control kind {name} (supported: KIND_RESET)"
        elif req.seed < 0:
            ack.error = f"seed must be >= 0, got {req.seed}"
        else:
            try:
                self.reset(int(req.seed))
                ack.accepted = True
            except (ValueError, OSError) as exc:  # a scene that no longer loads: the old world stays
                ack.error = f"reset to seed {req.seed} failed, the previous world is kept: {exc}"
        if ack.error:
            log.warning("sim control refused: %s", ack.error)
        with self.runner.lock:
            ack.sim_time_s = self.sim.t_s
            ack.header.CopyFrom(common_pb2.Header(stamp_ns=self._stamp(self.sim), frame_id="world"))
        return ack

    def reset(self, seed: int) -> None:
        """Replace the world by the one of ``seed`` (drone "0" seated by hand), as the lock-step
        evaluation builds it. The new world is built outside the lock (it takes about a second) and
        swapped in under it; the Tello emulators and the UGV read ``runner.sim`` on every call. A
        drone keeps its SDK session (it was picked up and put back, not switched off)."""
        with self._reset_lock:
            new = build_world(self.s, seed, seat_by_hand=True)
            with self.runner.lock:
                old = self.runner.sim
                for did in new.drone_ids:
                    new.drone(did).sdk_mode = old.drone(did).sdk_mode
                # stamps never go backwards: the new clock starts where the old one stopped (or now)
                last_ns = self._stamp(old)
                self.t0_ns = max(time.time_ns(), last_ns + 1_000_000) - int(new.t_s * 1e9)
                self._sensor = new.rgbd_sensor(77)
                self.runner.swap(new)
                self.seed = seed
                self.resets += 1
        log.info("world reset to seed %d (reset %d)", seed, self.resets)

    def health_counters(self) -> dict[str, float]:
        return {"sim.seed": float(self.seed), "sim.resets": float(self.resets)}
