"""The ``sim`` service: the world in real time behind the real protocols.

- the rover base on a pseudo-terminal (Waveshare UGV JSON), linked at ``rover_serial_link``;
- one Tello SDK emulator per drone on 127.0.0.(1+i):``tello_port``;
- the rover's raw camera as ``resight.v1.RgbdFrame`` on ``keys.sim_camera(rover_id)`` at
  ``camera_hz`` (depth 16UC1, depth_scale 1000);
- truth ``resight.v1.TruthPose`` on ``keys.sim_truth(kind, id)`` at ``truth_hz``. Truth nowhere else.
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

from resight_sim.lockstep import SimConfig, Simulation, Snapshot
from resight_sim.realtime import RealtimeRunner
from resight_sim.settings import SimSettings
from resight_sim.tello.emulator import TelloEmulator
from resight_sim.ugv import UgvBase

log = logging.getLogger(__name__)


def drone_host(base: str, index: int) -> str:
    return str(ipaddress.ip_address(base) + index)


class SimService:
    def __init__(self, node: Node, settings: SimSettings) -> None:
        self.node = node
        self.s = settings
        self.sim = Simulation(
            SimConfig(seed=settings.seed, scene=settings.scene, drones=settings.drones, rover_id=settings.rover_id)
        )
        self.runner = RealtimeRunner(self.sim, settings.time_scale)
        self.t0_ns = time.time_ns()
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

    def _stamp(self, sim: Simulation) -> int:
        return self.t0_ns + int(sim.t_s * 1e9)

    def start(self) -> None:
        s = self.s
        if s.serial:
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
        (from a pose snapshot), so rendering never stalls physics or the truth stream."""
        period = 1.0 / self.s.camera_hz
        next_t = self.sim.t_s
        while self.runner.wait_sim_time(next_t, self._stop):
            with self.runner.lock:
                snap = self.sim.rover_snapshot()
                t_s = self.sim.t_s
            next_t = max(next_t + period, t_s)
            try:
                self._publish_camera(self.sim, snap, t_s)
            except Exception as exc:  # keep the stream alive; one bad frame is logged, not fatal
                log.error("rover camera frame lost: %s", exc)

    def _publish_camera(self, sim: Simulation, snap: Snapshot, t_s: float) -> None:
        rgb, depth_m, _ = sim.rover_rgbd(snap, self._sensor)
        depth_mm = np.clip(np.round(depth_m * 1000.0), 0, 65535).astype(np.uint16)
        self._seq += 1
        rid = self.s.rover_id
        msg = rover_pb2.RgbdFrame(
            header=common_pb2.Header(stamp_ns=self.t0_ns + int(t_s * 1e9), frame_id=f"rover/{rid}/camera"),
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
