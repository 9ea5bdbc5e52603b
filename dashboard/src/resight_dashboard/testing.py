"""Real frames for tests and demos of the dashboard (seeded, deterministic content per seq)."""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from resight import geometry
from resight.v1 import common_pb2, drone_pb2, rover_pb2, tracker_pb2

TOKEN = "test-token-123456"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def rgbd_frame(seq: int, rover_id: str = "0", w: int = 320, h: int = 240) -> rover_pb2.RgbdFrame:
    """Left half red, right half blue; depth 1 m left, 3 m right, a hole top-left; green varies with seq."""
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[:, : w // 2] = (200, 20 + seq % 50, 30)
    rgb[:, w // 2 :] = (30, 40, 210)
    depth = np.full((h, w), 1000, np.uint16)
    depth[:, w // 2 :] = 3000
    depth[: h // 4, : w // 4] = 0
    intr = geometry.intrinsics_from_hfov(w, h, math.radians(69))
    return rover_pb2.RgbdFrame(
        header=common_pb2.Header(stamp_ns=time.time_ns(), frame_id=f"rover/{rover_id}/camera"),
        rover_id=rover_id,
        seq=seq,
        intrinsics=intr,
        color=geometry.image_msg(rgb, "rgb8"),
        depth=geometry.image_msg(depth, "16UC1"),
        depth_scale=1000.0,
    )


def drone_state(drone_id: str = "0", battery: float = 87.0) -> drone_pb2.DroneState:
    return drone_pb2.DroneState(
        header=common_pb2.Header(stamp_ns=time.time_ns(), frame_id=f"drone/{drone_id}/body"),
        drone_id=drone_id,
        battery_pct=battery,
        height_m=1.25,
        tof_m=1.31,
        flying=True,
        yaw_rad=0.2,
    )


def tracked_pose(drone_id: str = "0", x: float = 1.0, y: float = 0.5) -> tracker_pb2.TrackedPose:
    T = geometry.body_pose(x, y, 1.2, 0.3)
    # Covariance with a 0.2 m x 0.1 m (1 sigma) ellipse rotated by 30 degrees in x-y.
    th = math.radians(30)
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    C2 = R @ np.diag([0.04, 0.01]) @ R.T
    cov = [C2[0, 0], C2[0, 1], 0.0, C2[1, 0], C2[1, 1], 0.0, 0.0, 0.0, 0.02]
    return tracker_pb2.TrackedPose(
        header=common_pb2.Header(stamp_ns=time.time_ns(), frame_id="world"),
        drone_id=drone_id,
        position_m=geometry.vec3([x, y, 1.2]),
        yaw_rad=0.3,
        T_world_body=geometry.T_to_pose(T),
        covariance=cov,
        vo_used=True,
        rover_used=True,
        vo_features=123,
    )


def video_frame(seq: int, drone_id: str = "0", w: int = 480, h: int = 360) -> drone_pb2.DroneVideoFrame:
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[..., 1] = 100 + (seq * 37) % 120
    rgb[h // 3 : 2 * h // 3, w // 3 : 2 * w // 3] = (250, 250, 250)
    return drone_pb2.DroneVideoFrame(
        header=common_pb2.Header(stamp_ns=time.time_ns(), frame_id=f"drone/{drone_id}/camera"),
        drone_id=drone_id,
        seq=seq,
        intrinsics=geometry.intrinsics_from_hfov(w, h, math.radians(82.6)),
        image=geometry.image_msg(rgb, "rgb8"),
    )


@dataclass
class RunningDashboard:
    proc: subprocess.Popen[bytes]
    url: str
    log_path: Path

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")


_URL = re.compile(rb"dashboard: (http://[^/\s]+/)")


@contextmanager
def run_dashboard(env: dict[str, str], workdir: Path, timeout_s: float = 30.0) -> Iterator[RunningDashboard]:
    """``python -m resight_dashboard`` as a child process (port 0 → a free port, read from its log).

    ``env`` adds to the current environment (bus endpoint, key prefix, token, ...). The process is
    stopped with SIGTERM (then SIGKILL) when the block ends.
    """
    log_path = workdir / "dashboard.log"
    full = {
        **os.environ,
        "RESIGHT_DASHBOARD_PORT": "0",
        "RESIGHT_DATA_DIR": str(workdir / "data"),
        "RESIGHT_RUN_DIR": str(workdir / "run"),
        **env,
    }
    with open(log_path, "wb") as logf:
        proc = subprocess.Popen([sys.executable, "-m", "resight_dashboard"], stdout=logf, stderr=logf, env=full)
    try:
        deadline = time.monotonic() + timeout_s
        url = None
        while url is None:
            m = _URL.search(log_path.read_bytes())
            if m:
                url = m.group(1).decode()
                break
            if proc.poll() is not None:
                raise RuntimeError(f"dashboard exited with {proc.returncode}: {log_path.read_text()[-2000:]}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"dashboard did not log its URL in {timeout_s:g} s: {log_path.read_text()[-2000:]}")
            time.sleep(0.05)
        yield RunningDashboard(proc, url, log_path)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
