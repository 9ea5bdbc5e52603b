"""The simulated rover: differential drive, drifting wheel odometry, the base's IMU and battery,
and the RGB-D camera's depth model.

Wheel odometry: each encoder over-reads by its own scale factor, chosen so that the odometry's
distance is ``odom_distance_err`` (default 2 %) too long and its heading turns by
``odom_yaw_drift_deg_per_m`` (default 1°/m) per metre driven; the signs are drawn from the seed.
The odometry integrates the measured wheel distances with the nominal track width.

Depth model (``rgbd_noise``): range limits [``min_range_m``, ``max_range_m``]; Gaussian noise with
σ = ``k_noise · z²``; holes at depth discontinuities (relative jump > ``edge_rel``), on dark
surfaces (luminance < ``dark_luma``, with probability ``dark_hole_p``), beyond
``far_start_m`` (probability rising to 1 at the maximum range), and random speckle; millimetre
quantisation. The colour image gets sensor noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from resight.geometry import camera_from_body, make_T, rot_z, wrap_angle

from resight_sim import bodies, kernels

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]
U16 = npt.NDArray[np.uint16]


@dataclass(frozen=True)
class RoverParams:
    track_m: float = bodies.ROVER_TRACK_M
    max_wheel_mps: float = 0.8
    max_accel_mps2: float = 1.0
    odom_distance_err: float = 0.02
    odom_yaw_drift_deg_per_m: float = 1.0
    odom_noise_m_per_m: float = 0.001
    cmd_timeout_s: float | None = 1.0  # the base stops when a speed command is not renewed
    battery_full_v: float = 12.6
    battery_empty_v: float = 10.5
    battery_drain_v_per_s: float = 0.0002
    imu_noise_deg: float = 0.1


@dataclass(frozen=True)
class DepthParams:
    min_range_m: float = 0.2
    max_range_m: float = 6.0
    k_noise: float = 0.0025  # σ = k z² (m)
    edge_rel: float = 0.06
    dark_luma: float = 28.0
    dark_hole_p: float = 0.7
    far_start_m: float = 4.5
    speckle_p: float = 0.004
    rgb_noise: float = 2.0


class RoverModel:
    """Truth pose ``T_world_base``, wheel odometry ``odom_T_world_base``, camera and deck poses."""

    def __init__(
        self,
        rover_id: str,
        x: float,
        y: float,
        yaw_rad: float,
        rng: np.random.Generator,
        params: RoverParams | None = None,
    ) -> None:
        self.rover_id = rover_id
        self.name = f"rover/{rover_id}"
        self.p = params or RoverParams()
        self.rng = rng
        self.x, self.y, self.yaw = x, y, yaw_rad
        self.ox, self.oy, self.oyaw = x, y, yaw_rad  # odometry
        self.v_left = self.v_right = 0.0  # actual wheel speeds
        self.cmd_left = self.cmd_right = 0.0
        self.cmd_t_s = -math.inf
        self.t_s = 0.0
        self.odometer_left_m = 0.0  # measured (encoder) distance
        self.odometer_right_m = 0.0
        sd = 1.0 if rng.random() < 0.5 else -1.0
        sy = 1.0 if rng.random() < 0.5 else -1.0
        half = 0.5 * math.radians(self.p.odom_yaw_drift_deg_per_m) * self.p.track_m
        self.scale_left = 1.0 + sd * self.p.odom_distance_err - sy * half
        self.scale_right = 1.0 + sd * self.p.odom_distance_err + sy * half
        self.battery_v = self.p.battery_full_v - rng.uniform(0.0, 0.4)
        self.distance_m = 0.0
        self.velocity_mps = 0.0
        self.yaw_rate_radps = 0.0

    # --- commands -------------------------------------------------------------------------
    def set_wheel_speeds(self, left_mps: float, right_mps: float) -> None:
        """Target wheel speeds (m/s), clamped to the base's limit; renew within ``cmd_timeout_s``."""
        if not (math.isfinite(left_mps) and math.isfinite(right_mps)):
            raise ValueError(f"wheel speeds must be finite, got L={left_mps!r} R={right_mps!r}")
        m = self.p.max_wheel_mps
        self.cmd_left = max(-m, min(m, float(left_mps)))
        self.cmd_right = max(-m, min(m, float(right_mps)))
        self.cmd_t_s = self.t_s

    def set_twist(self, linear_mps: float, angular_radps: float) -> None:
        h = self.p.track_m / 2
        self.set_wheel_speeds(linear_mps - angular_radps * h, linear_mps + angular_radps * h)

    def place(self, x: float, y: float, yaw_rad: float) -> None:
        """Teleport the rover (truth and odometry)."""
        self.x, self.y, self.yaw = x, y, yaw_rad
        self.ox, self.oy, self.oyaw = x, y, yaw_rad

    # --- time -------------------------------------------------------------------------------
    def step(self, dt: float, t_s: float) -> None:
        self.t_s = t_s
        p = self.p
        tl, tr = self.cmd_left, self.cmd_right
        if p.cmd_timeout_s is not None and t_s - self.cmd_t_s > p.cmd_timeout_s:
            tl = tr = 0.0
        dv = p.max_accel_mps2 * dt
        self.v_left += max(-dv, min(dv, tl - self.v_left))
        self.v_right += max(-dv, min(dv, tr - self.v_right))
        dl, dr = self.v_left * dt, self.v_right * dt
        # truth: exact midpoint integration of the unicycle
        ds, dth = (dl + dr) / 2, (dr - dl) / p.track_m
        mid = self.yaw + dth / 2
        self.x += ds * math.cos(mid)
        self.y += ds * math.sin(mid)
        self.yaw = wrap_angle(self.yaw + dth)
        self.distance_m += abs(ds)
        self.velocity_mps = ds / dt if dt > 0 else 0.0
        self.yaw_rate_radps = dth / dt if dt > 0 else 0.0
        # encoders: scale error + small noise
        nl = self.rng.normal(0.0, p.odom_noise_m_per_m * math.sqrt(abs(dl)) if dl else 0.0)
        nr = self.rng.normal(0.0, p.odom_noise_m_per_m * math.sqrt(abs(dr)) if dr else 0.0)
        ml, mr = dl * self.scale_left + nl, dr * self.scale_right + nr
        self.odometer_left_m += ml
        self.odometer_right_m += mr
        ods, odth = (ml + mr) / 2, (mr - ml) / p.track_m
        omid = self.oyaw + odth / 2
        self.ox += ods * math.cos(omid)
        self.oy += ods * math.sin(omid)
        self.oyaw = wrap_angle(self.oyaw + odth)
        load = abs(self.v_left) + abs(self.v_right)
        self.battery_v = max(p.battery_empty_v, self.battery_v - p.battery_drain_v_per_s * dt * (0.3 + load))

    # --- poses ------------------------------------------------------------------------------
    @property
    def T_world_base(self) -> F64:
        return make_T(rot_z(self.yaw), (self.x, self.y, 0.0))

    @property
    def odom_T_world_base(self) -> F64:
        return make_T(rot_z(self.oyaw), (self.ox, self.oy, 0.0))

    @property
    def T_base_camera(self) -> F64:
        return camera_from_body(np.eye(4), bodies.ROVER_CAMERA_IN_BASE_M)

    camera_T_base = T_base_camera  # the camera's pose in the base frame (alias)

    @property
    def T_world_camera(self) -> F64:
        return self.T_world_base @ self.T_base_camera

    @property
    def deck_T_world(self) -> F64:
        """Deck centre on its top surface, z up (T_world_deck)."""
        return self.T_world_base @ bodies.T_base_deck()

    @property
    def seat_T_world(self) -> F64:
        """Nominal body pose of the seated drone (T_world_seat)."""
        return self.T_world_base @ bodies.T_base_seat()

    def imu_rpy_deg(self) -> tuple[float, float, float]:
        n = self.p.imu_noise_deg
        return (
            float(self.rng.normal(0, n)),
            float(self.rng.normal(0, n)),
            math.degrees(self.yaw) + float(self.rng.normal(0, n)),
        )


class RgbdSensor:
    """The RGB-D sensor model with its own seeded random tables (cheap per frame)."""

    TABLE = 1 << 22

    def __init__(self, rng: np.random.Generator, params: DepthParams | None = None) -> None:
        self.p = params or DepthParams()
        self.rng = rng
        self._n = rng.standard_normal(self.TABLE, dtype=np.float32)
        self._u = rng.random(self.TABLE, dtype=np.float32)

    def __call__(self, rgb: U8, depth: F32) -> tuple[U8, F32]:
        """A sensor frame: noisy colour and depth in metres (0 = hole), millimetre steps."""
        col, _, depth_m = self._frame(rgb, depth, metres=True)
        return col, depth_m

    def frame_mm(self, rgb: U8, depth: F32) -> tuple[U8, U16]:
        """The same frame with the depth in millimetres (uint16, 0 = hole), as the wire carries it
        (``depth_scale`` 1000): the metres of ``__call__`` are these / 1000."""
        col, mm, _ = self._frame(rgb, depth, metres=False)
        return col, mm

    def _frame(self, rgb: U8, depth: F32, metres: bool) -> tuple[U8, U16, F32]:
        p = self.p
        z = np.ascontiguousarray(depth, dtype=np.float32)
        mm = np.empty(z.shape, np.uint16)
        out = np.empty_like(z) if metres else np.empty((0, 0), np.float32)
        col = np.empty(rgb.shape, np.uint8)
        kernels.depth_noise(
            z,
            np.ascontiguousarray(rgb),
            self._n,
            self._u,
            int(self.rng.integers(0, self.TABLE)),
            int(p.rgb_noise * 2),
            p.min_range_m,
            p.max_range_m,
            p.k_noise,
            p.edge_rel,
            p.dark_luma,
            p.dark_hole_p,
            p.far_start_m,
            p.speckle_p,
            out,
            mm,
            col,
        )
        return col, mm, out


def rgbd_noise(rgb: U8, depth: F32, rng: np.random.Generator, p: DepthParams | None = None) -> tuple[U8, F32]:
    """A realistic sensor frame from the truth render (see the module docstring); one-off use —
    keep an :class:`RgbdSensor` for a stream of frames."""
    return RgbdSensor(rng, p)(rgb, depth)
