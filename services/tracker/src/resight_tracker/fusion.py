"""Fusion of the drone's visual odometry with the rover's detection: the linear Kalman filter of the
paper's eq. (1)–(6), on filterpy. Pure: numpy in, numpy out.

State ``x = [p_x, p_y, p_z, v_x, v_y, v_z]`` (world frame, m and m/s) with covariance ``P``; the yaw has
its own scalar filter (yaw comes from VO, paper III.B).

The paper writes one cycle as

    (1) P̄ = P + Q                         Q: noise of the depth camera
    (5) x̄ = N_rover · Depth_rover          the rover's detection (ray of the box × its smallest depth)
    (2) z = Pos_VO                          the VO position (eq. 3: min reprojection error)
    (4) K = P̄ Hᵀ (H P̄ Hᵀ + R)⁻¹
    (5) x = x̄ + K (z − H x̄)
    (6) P = (I − K H) P̄                    (printed "P̄ + K H P̄"; the sign is the textbook one)

i.e. the rover's detection *is* the prior and VO the measurement. We keep that mapping but make the
prior come from the locomotion model (III.A) when the rover does not see the drone, which the paper's
form cannot do. One cycle here:

    predict   x̄ = F x + B u,  P̄ = F P Fᵀ + Q        u = commanded displacement over dt (locomotion
                                                     model); Q grows with |u| (Table I: 8–15 % per move)
    rover     x̄ ← x̄ + K_r (x_rover − H x̄),  R_r = depth-camera noise (∝ depth², eq. 1's Q)
    VO        x  = x̄ + K (z_VO − H x̄),       R_vo from the PnP reprojection residual (eq. 2–5)
              P  = (I − K H) P̄                                                    (eq. 6)

With an uninformative locomotion prior the rover update sets x̄ = x_rover and P̄ = R_r, which is exactly
the paper's (1) and (5); the VO update is then its (4)–(6). Missing measurements use filterpy's
``update(None)``: out of the rover's view → VO alone; VO lost → rover detection and the locomotion model;
both missing → the locomotion model alone, with P growing until the track is declared lost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from resight import geometry

F64 = npt.NDArray[np.float64]

H_POS: F64 = np.hstack([np.eye(3), np.zeros((3, 3))])  # z = H x picks the position


@dataclass(frozen=True)
class FusionParams:
    # process noise: white acceleration (m/s²)² density, and the locomotion model's relative error
    accel_noise: float = 0.5
    command_rel_sigma: float = 0.15  # Table I: ~15 % per translation
    command_timing_sigma: float = 0.5  # the profile timing is a guess: sigma per step ∝ its increment
    yaw_command_rel_sigma: float = 0.10  # Table I: ~10 % per rotation
    yaw_timing_sigma: float = 0.5  # the rotation profile's timing is a guess, as for translations
    yaw_rate_noise: float = 0.02  # rad/√s while hovering
    drift_sigma_mps: float = 0.03  # position random walk while hovering, m/√s
    # measurement noise
    vo_sigma_m: float = 0.03
    vo_yaw_sigma_rad: float = 0.01
    rover_sigma_rel: float = 0.02  # depth noise ∝ depth (RGB-D camera)
    rover_sigma_min_m: float = 0.03
    # the track is lost when the position's standard deviation exceeds this
    lost_sigma_m: float = 1.0
    # gate: a measurement further than this many sigmas from the prediction is rejected
    gate_sigmas: float = 5.0
    # the range finder (ToF, down), as a lower bound on the height: its noise
    range_sigma_m: float = 0.03
    # the drone's height reading above its take-off point (Tello ``h``, whole cm) plus the take-off
    # point's height, as a measurement of z: its noise (cm rounding, the seat estimate's z, a reading up to
    # two state periods old)
    height_sigma_m: float = 0.02
    # VO fault: VO's frame-to-frame noise is small but its error is not white (a wrong anchor in a
    # repetitive texture is a bias it keeps). When this many rover detections in a row each lie
    # further than ``vo_fault_sigmas`` of the rover's own σ (and at least ``vo_fault_min_m``) from
    # the estimate, and agree with each other, the estimate is re-seated on the rover's detection.
    vo_fault_detections: int = 3
    vo_fault_sigmas: float = 2.5
    vo_fault_min_m: float = 0.05


def preload() -> None:
    """Import filterpy now. Its package loads scipy.stats (≈ 1.8 s on a 2-core machine), so it is
    imported when the first filter is made, not with this module; a service calls this on a
    background thread at start so the first hand-over does not wait for it."""
    import filterpy.kalman  # noqa: F401


class DroneFilter:
    """Position/velocity Kalman filter (filterpy) plus a scalar yaw filter."""

    def __init__(
        self,
        p0_m: npt.ArrayLike,
        yaw0_rad: float,
        params: FusionParams | None = None,
        p0_sigma_m: float = 0.02,
        yaw0_sigma_rad: float = 0.01,
    ) -> None:
        from filterpy.kalman import KalmanFilter

        self.params = params or FusionParams()
        kf = KalmanFilter(dim_x=6, dim_z=3)
        kf.x = np.zeros((6, 1))
        kf.x[:3, 0] = np.asarray(p0_m, dtype=np.float64).reshape(3)
        kf.P = np.diag([p0_sigma_m**2] * 3 + [0.01] * 3)
        kf.H = H_POS.copy()
        kf.R = np.eye(3) * self.params.vo_sigma_m**2
        self.kf = kf
        yf = KalmanFilter(dim_x=1, dim_z=1)
        yf.x = np.array([[yaw0_rad]])
        yf.P = np.array([[yaw0_sigma_rad**2]])
        yf.H = np.array([[1.0]])
        yf.F = np.array([[1.0]])
        self.yf = yf
        self.rejected = 0
        # distance flown on the locomotion model alone since the last position fix: its error is a
        # bias (Table I: forward always overshoots), so σ grows with the distance, not its square root
        self.dead_reckoned_m = 0.0

    # -- state --------------------------------------------------------------------------------
    @property
    def position(self) -> F64:
        return np.asarray(self.kf.x[:3, 0], dtype=np.float64).copy()

    @property
    def velocity(self) -> F64:
        return np.asarray(self.kf.x[3:, 0], dtype=np.float64).copy()

    @property
    def position_cov(self) -> F64:
        return np.asarray(self.kf.P[:3, :3], dtype=np.float64).copy()

    @property
    def yaw(self) -> float:
        return float(self.yf.x[0, 0])

    @property
    def yaw_var(self) -> float:
        return float(self.yf.P[0, 0])

    @property
    def lost(self) -> bool:
        return geometry.position_sigma_m(self.position_cov) > self.params.lost_sigma_m

    # -- predict --------------------------------------------------------------------------------
    def predict(
        self, dt_s: float, command_displacement_m: npt.ArrayLike | None = None, command_yaw_rad: float = 0.0
    ) -> None:
        """Locomotion model. With a commanded displacement ``u`` over ``dt``: p̄ = p + u, v̄ = u / dt and
        Q = (rel σ · |u|)² + white acceleration; without one: constant velocity."""
        if dt_s <= 0:
            return
        p = self.params
        q = p.accel_noise
        # white-noise acceleration, per axis: [[dt⁴/4, dt³/2], [dt³/2, dt²]] q
        Q = np.zeros((6, 6))
        Q[:3, :3] = np.eye(3) * dt_s**4 / 4 * q
        Q[:3, 3:] = Q[3:, :3] = np.eye(3) * dt_s**3 / 2 * q
        Q[3:, 3:] = np.eye(3) * dt_s**2 * q
        if command_displacement_m is not None:
            u = np.asarray(command_displacement_m, dtype=np.float64).reshape(3, 1)
            F = np.zeros((6, 6))
            F[:3, :3] = np.eye(3)  # p̄ = p + u
            B = np.vstack([np.eye(3), np.eye(3) / dt_s])  # v̄ = u / dt
            du = float(np.linalg.norm(u))
            d0 = self.dead_reckoned_m
            self.dead_reckoned_m = d0 + du
            # σ after D metres of commands alone = rel σ · D:  Q = rel² ((d0 + du)² − d0²)
            q_cmd = p.command_rel_sigma**2 * ((d0 + du) ** 2 - d0**2) + p.drift_sigma_mps**2 * dt_s
            q_cmd += (p.command_timing_sigma * du) ** 2
            Q[:3, :3] += np.eye(3) * q_cmd
            Q[3:, 3:] += np.eye(3) * (p.command_rel_sigma * du / dt_s) ** 2
            self.kf.predict(u=u, B=B, F=F, Q=Q)  # x̄ = F x + B u, P̄ = F P Fᵀ + Q
        else:
            F = np.eye(6)
            F[:3, 3:] = np.eye(3) * dt_s  # p̄ = p + v dt
            Q[:3, :3] += np.eye(3) * p.drift_sigma_mps**2 * dt_s
            self.kf.predict(F=F, Q=Q)
        # yaw: ψ̄ = ψ + Δψ_cmd, σ̄² = σ² + ((rel σ + timing σ) · |Δψ|)² + q_ψ dt
        sy = (p.yaw_command_rel_sigma + p.yaw_timing_sigma) * abs(command_yaw_rad)
        self.yf.predict(
            u=np.array([[command_yaw_rad]]),
            B=np.array([[1.0]]),
            Q=np.array([[sy * sy + p.yaw_rate_noise**2 * dt_s]]),
        )

    # -- updates --------------------------------------------------------------------------------
    def _gated_update(self, z: F64 | None, R: F64) -> bool:
        if z is None:
            self.kf.update(None)
            return False
        z = np.asarray(z, dtype=np.float64).reshape(3, 1)
        y = z - H_POS @ self.kf.x  # innovation
        S = H_POS @ self.kf.P @ H_POS.T + R  # S = H P̄ Hᵀ + R
        d2 = float((y.T @ np.linalg.solve(S, y))[0, 0])
        if d2 > self.params.gate_sigmas**2 * 3:
            self.rejected += 1
            self.kf.update(None)
            return False
        self.kf.update(z, R=R, H=H_POS)  # K = P̄Hᵀ S⁻¹ (4); x = x̄ + K y (5); P (6)
        self.dead_reckoned_m = 0.0
        return True

    def rover_sigma(self, depth_m: float) -> float:
        return max(self.params.rover_sigma_min_m, self.params.rover_sigma_rel * depth_m**2)

    def update_rover(self, position_world_m: npt.ArrayLike | None, depth_m: float = 1.0) -> bool:
        """The rover's detection (eq. 5's x̄), with the depth camera's noise (eq. 1's Q) as R."""
        if position_world_m is None:
            return self._gated_update(None, np.eye(3))
        s = self.rover_sigma(depth_m)
        return self._gated_update(np.asarray(position_world_m, dtype=np.float64), np.eye(3) * s * s)

    def update_height_above(self, z_min_m: float) -> bool:
        """The range finder's bound: the drone is at least ``z_min_m`` above the floor (the ToF reads
        the distance to whatever is below, the floor or something on it, so never more than the
        height). One-sided: an estimate above the bound is left alone. An estimate below it by more
        than three σ of the difference is proven wrong: its variance grows by the gap, on every axis
        (the whole position is suspect, so VO and the rover's detections may correct it again), and
        the update puts z on the bound. True when the bound was applied."""
        z = float(self.kf.x[2, 0])
        r = self.params.range_sigma_m
        gap = z_min_m - z
        if gap <= r:
            return False
        P = self.kf.P
        if gap * gap > 9.0 * (float(P[2, 2]) + r * r):
            P[:3, :3] += np.eye(3) * gap * gap
        H = np.zeros((1, 6))
        H[0, 2] = 1.0
        self.kf.update(np.array([[z_min_m]]), R=np.array([[r * r]]), H=H)  # x = x̄ + K (z − H x̄)
        return True

    def update_height(self, z_m: float) -> bool:
        """The drone's own height reading as a measurement of z (σ ``height_sigma_m``), gated like the
        other measurements (on z alone). True when it was used."""
        r = self.params.height_sigma_m
        H = np.zeros((1, 6))
        H[0, 2] = 1.0
        y = z_m - float(self.kf.x[2, 0])
        S = float(self.kf.P[2, 2]) + r * r
        if y * y > self.params.gate_sigmas**2 * S:
            self.rejected += 1
            return False
        self.kf.update(np.array([[z_m]]), R=np.array([[r * r]]), H=H)  # x = x̄ + K (z − H x̄)
        return True

    def reseat(self, position_world_m: npt.ArrayLike, sigma_m: float) -> None:
        """Put the position on an absolute fix the estimate had drifted away from (eq. 5 alone:
        x̄ = the rover's detection, P̄ = its noise); the velocity is kept."""
        self.kf.x[:3, 0] = np.asarray(position_world_m, dtype=np.float64).reshape(3)
        self.kf.P[:3, :] = 0.0
        self.kf.P[:, :3] = 0.0
        self.kf.P[:3, :3] = np.eye(3) * sigma_m**2
        self.dead_reckoned_m = 0.0

    def update_yaw(self, yaw_rad: float, sigma_rad: float) -> None:
        """The attitude sensor's yaw (tied to the world, with its σ) as a measurement of the yaw."""
        x = self.yaw
        z = x + math.remainder(yaw_rad - x, 2 * math.pi)
        self.yf.update(np.array([[z]]), R=np.array([[sigma_rad**2]]))

    def update_vo(
        self,
        position_world_m: npt.ArrayLike | None,
        yaw_rad: float | None = None,
        sigma_m: float | None = None,
    ) -> bool:
        """The VO pose (eq. 2–3) as the measurement z."""
        if position_world_m is None:
            used = self._gated_update(None, np.eye(3))
        else:
            s = sigma_m if sigma_m is not None else self.params.vo_sigma_m
            used = self._gated_update(np.asarray(position_world_m, dtype=np.float64), np.eye(3) * s * s)
        if yaw_rad is not None:
            # unwrap the measurement next to the prediction so the residual is in (-π, π]
            x = self.yaw
            z = x + math.remainder(yaw_rad - x, 2 * math.pi)
            self.yf.update(np.array([[z]]), R=np.array([[self.params.vo_yaw_sigma_rad**2]]))
        else:
            self.yf.update(None)
        return used
