"""One drone's tracker: the locomotion model, VO and the filter put together. Pure (no bus, no I/O);
the service and the lock-step evaluation drive the same object.

Per drone frame: the locomotion model advances the commanded motion (III.A: accelerate, cruise,
decelerate along the command, yaw from the rotation command) → filter prediction; the predicted pose
seeds the VO's feature tracks (Fig. 7) and PnP; the VO pose is the measurement (eq. 2–3); a rover
detection, when there is one, updates the same filter (eq. 5). Yaw comes from VO (III.B).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from resight import geometry

from resight_tracker.fusion import DroneFilter, FusionParams
from resight_tracker.vo import (
    DepthProvider,
    DroneVO,
    RenderedView,
    RenderProvider,
    VoParams,
    VoResult,
    camera_heading,
)

log = logging.getLogger(__name__)

F64 = npt.NDArray[np.float64]


@dataclass
class Motion:
    """A commanded motion in the body frame at its start: displacement (m) and yaw change (rad)."""

    displacement_body_m: F64
    yaw_rad: float
    duration_s: float
    t0_s: float
    yaw0_rad: float
    start_m: F64 = field(default_factory=lambda: np.zeros(3))

    def progress(self, t_s: float) -> float:
        """Fraction done at ``t_s``: smooth accelerate / cruise / decelerate (0 → 1)."""
        if self.duration_s <= 0:
            return 1.0
        s = min(1.0, max(0.0, (t_s - self.t0_s) / self.duration_s))
        return 0.5 - 0.5 * math.cos(math.pi * s)

    def world_displacement(self, frac: float) -> F64:
        c, s = math.cos(self.yaw0_rad), math.sin(self.yaw0_rad)
        d = self.displacement_body_m * frac
        return np.array([c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]])


@dataclass
class Estimate:
    t_s: float
    position_m: F64
    yaw_rad: float
    covariance: F64
    yaw_var: float
    vo: VoResult | None
    vo_used: bool
    rover_used: bool
    lost: bool
    T_world_body: F64 = field(default_factory=lambda: np.eye(4))


@dataclass(frozen=True)
class TrackerParams:
    nominal_speed_mps: float = 0.5
    nominal_rate_radps: float = math.radians(45.0)
    motion_overhead_s: float = 1.0
    # the attitude sensor's yaw as a heading prior on every VO pose (Tello: integer degrees, 0.3° of
    # noise, gyro drift). Its offset to the world is taken at the hand-over (the seat's yaw, from the
    # rover's map), then kept by a Kalman filter of its own: a random walk of heading_walk_rad_sqrt_s
    # (an assumption: 0.05°/√s, 2.5 times the simulator's gyro) measured by what each VO pose's pixels
    # alone say of the heading, weighed by how well they say it (facing far walls: hardly at all).
    # A step between two readings faster than heading_jump_radps (no Tello turns that fast) is its
    # reference moving (a reset, a bump): the offset takes the step up, the world yaw goes on. The
    # prior's σ adds the yaw rate over the reading's age and the video's lag; above heading_max_sigma_rad
    # it is not used. Each reading also measures the filter's yaw (VO lost at altitude, the drone
    # drifting round: lock-step hover drift seed 15 turned 13° while its estimate said 2°)
    heading_prior: bool = True
    heading_sigma_rad: float = math.radians(0.5)
    heading_walk_rad_sqrt_s: float = math.radians(0.05)
    heading_lag_s: float = 0.15
    heading_max_sigma_rad: float = math.radians(3.0)
    heading_jump_radps: float = math.radians(200.0)
    heading_max_age_s: float = 0.5
    fusion: FusionParams = field(default_factory=FusionParams)
    vo: VoParams = field(default_factory=VoParams)


class DroneTracker:
    """Tracks one drone from its first (seated) frame on."""

    def __init__(
        self,
        K_drone: F64,
        t_body_camera_m: npt.ArrayLike = (0.0, 0.0, 0.0),
        params: TrackerParams | None = None,
        seed: int = 0,
    ) -> None:
        self.params = params or TrackerParams()
        self.T_body_camera = geometry.make_T(geometry.R_BODY_CAMERA, t_body_camera_m)
        self.T_camera_body = geometry.inv_T(self.T_body_camera)
        self.vo = DroneVO(K_drone, self.params.vo, seed=seed)
        self.filter: DroneFilter | None = None
        self.motion: Motion | None = None
        self._motion_frac = 0.0
        self.t_s = 0.0
        self.pitch_rad = 0.0
        self.roll_rad = 0.0
        self.attitude_known = False  # set_attitude() was called: roll/pitch are the ARS's, not 0
        self._disagree: list[F64] = []  # consecutive rover detections far from the estimate
        self.reseats = 0
        self.reanchors = 0  # re-seated on anchors that agreed against the estimate's σ
        # the last range finder reading while flying, levelled (m), and when: a lower bound on the height
        self.range_m = math.nan
        self.range_t_s = -math.inf
        self.range_max_age_s = 0.2  # two state periods: descending at 0.3 m/s an older one bounds too high
        self.range_margin_m = 0.3  # a detection this far below the bound is not the drone
        self.range_fixes = 0  # estimates pulled up to the range finder's bound
        self.detections_below_range = 0  # rover detections refused: below the range finder's bound
        # the drone's height reading above its take-off point (m) and when; with the take-off point's
        # height (the hand-over seat's, None for a track taken over in flight) a measurement of z
        self.height_m = math.nan
        self.height_t_s = -math.inf
        self.height_ref_m: float | None = None
        self._height_used_t_s = -math.inf
        self.height_fixes = 0
        # the reference is dropped when the height gate has refused every VO position this long: the
        # take-off height or the reading is wrong (a reading that drifts), not every pose the VO finds
        self.height_distrust_s = 2.0
        self._height_refusing_since_t_s: float | None = None
        self.height_dropped = 0
        self._height_refusals_seen = 0
        # the attitude sensor's yaw (rad, ccw) and when, its rate over the readings of the last second,
        # and its offset to the world yaw (with the variance of that offset, and when it was last fixed)
        self.heading_imu_rad = math.nan
        self.heading_t_s = -math.inf
        self.heading_rate_radps = 0.0
        self._heading_hist: list[tuple[float, float]] = []  # (t, yaw) of the last second
        self.heading_offset_rad: float | None = None
        self.heading_offset_fixes = 0
        self._heading_used_t_s = -math.inf
        self.heading_offset_var = 0.0
        self.heading_offset_t_s = 0.0
        self.heading_rebases = 0
        self.depth_provider: DepthProvider | None = None
        # the rover's map rendered at a camera pose: (colour, depth m); enables the map-anchored VO
        self.render_provider: RenderProvider | None = None

    # -- set-up ---------------------------------------------------------------------------------
    def handover(
        self,
        t_s: float,
        image: npt.NDArray[np.uint8],
        T_world_body: F64,
        depth_m: npt.NDArray[np.float32],
        sigma_m: float = 0.02,
        yaw_sigma_rad: float = 0.01,
        height_m: float = 0.0,
    ) -> int:
        """Pre-flight: the seat pose (σ of its position and yaw) and the rendered depth of the rover's
        map at the drone camera. ``height_m``: the drone's height reading above its take-off point now
        (0 on the seat; NaN when unknown, e.g. a track taken over in flight: no height measurement)."""
        T_wc = T_world_body @ self.T_body_camera
        n3d = self.vo.start(image, T_wc, depth_m)
        self.filter = DroneFilter(
            T_world_body[:3, 3], geometry.yaw_of(T_world_body), self.params.fusion, sigma_m, yaw_sigma_rad
        )
        self.t_s = t_s
        self.height_ref_m = float(T_world_body[2, 3]) - height_m if math.isfinite(height_m) else None
        self.heading_offset_rad = None  # taken from the next heading reading, against the seat's yaw
        if math.isfinite(self.heading_imu_rad):
            self._take_heading_offset(t_s)
        return n3d

    # -- asynchronous renders of the map (the renderer service) -----------------------------------
    @property
    def asynchronous_renders(self) -> bool:
        return self.vo.asynchronous

    @asynchronous_renders.setter
    def asynchronous_renders(self, on: bool) -> None:
        """On: the VO's map anchors come from renders asked with :meth:`take_render_request` and
        answered with :meth:`deliver_render` (applied at the frame after the answer)."""
        self.vo.asynchronous = on

    def take_render_request(self) -> F64 | None:
        """The camera pose the VO wants the map rendered at (once; then it waits for the answer)."""
        T, self.vo.render_wanted = self.vo.render_wanted, None
        if T is not None:
            self.vo.render_outstanding = True
        return T

    def deliver_render(self, view: RenderedView | None) -> None:
        """The answer to the request taken last (None: it failed; a later frame asks again)."""
        if view is None:
            self.vo.render_failed()
        else:
            self.vo.deliver(view)

    def command(
        self,
        t_s: float,
        displacement_body_m: npt.ArrayLike,
        yaw_rad: float = 0.0,
        duration_s: float | None = None,
    ) -> None:
        """A new commanded motion starts at ``t_s`` (take-off = up, moves, rotations)."""
        f = self._f()
        d = np.asarray(displacement_body_m, dtype=np.float64).reshape(3)
        if duration_s is None:
            p = self.params
            duration_s = p.motion_overhead_s + max(
                float(np.linalg.norm(d)) / p.nominal_speed_mps, abs(yaw_rad) / p.nominal_rate_radps
            )
        self.motion = Motion(d, yaw_rad, duration_s, t_s, f.yaw, f.position)
        self._motion_frac = 0.0

    def motion_done(self) -> None:
        """The drone reported the command ended: the locomotion model stops adding motion."""
        self.motion = None

    def set_attitude(self, roll_rad: float, pitch_rad: float) -> None:
        """Roll and pitch from the drone's ARS (DroneState, the Tello's convention: pitch positive
        nose up, roll positive right side down), used for the predicted camera pose. Our body frame
        (x forward, y left, z up) has pitch positive nose down, so the pitch changes sign here."""
        self.roll_rad, self.pitch_rad = roll_rad, -pitch_rad
        self.attitude_known = True

    def set_heading(self, t_s: float, yaw_rad: float) -> None:
        """The attitude sensor's yaw (DroneState.yaw_rad: ccw, from its own reference)."""
        if not math.isfinite(yaw_rad) or t_s <= self.heading_t_s:
            return
        if math.isfinite(self.heading_imu_rad) and t_s - self.heading_t_s <= 0.5:
            step = geometry.wrap_angle(yaw_rad - self.heading_imu_rad)
            if abs(step) > self.params.heading_jump_radps * (t_s - self.heading_t_s) + math.radians(2.0):
                # the sensor's reference moved, the drone did not turn that fast: keep the world yaw
                log.info("heading: the attitude sensor's yaw stepped %.0f°: its reference moved", math.degrees(step))
                if self.heading_offset_rad is not None:
                    self.heading_offset_rad = geometry.wrap_angle(self.heading_offset_rad - step)
                self.heading_rebases += 1
                self._heading_hist = [(t, geometry.wrap_angle(y + step)) for t, y in self._heading_hist]
        # the rate over at least 0.3 s: integer degrees 0.1 s apart would make 10°/s of one step
        self._heading_hist = [(t, y) for t, y in self._heading_hist if t_s - t <= 1.0]
        old = [(t, y) for t, y in self._heading_hist if t_s - t >= 0.3]
        if old:
            t_o, y_o = old[-1]
            self.heading_rate_radps = geometry.wrap_angle(yaw_rad - y_o) / (t_s - t_o)
        elif self._heading_hist:
            t_o, y_o = self._heading_hist[0]
            step = abs(geometry.wrap_angle(yaw_rad - y_o))
            self.heading_rate_radps = 0.0 if step <= math.radians(1.5) else step / (t_s - t_o)
        else:
            self.heading_rate_radps = 0.0
        self._heading_hist.append((t_s, yaw_rad))
        self.heading_imu_rad, self.heading_t_s = yaw_rad, t_s
        if self.filter is not None and self.heading_offset_rad is None:
            self._take_heading_offset(t_s)

    def _take_heading_offset(self, t_s: float) -> None:
        f = self._f()
        self.heading_offset_rad = geometry.wrap_angle(f.yaw - self.heading_imu_rad)
        self.heading_offset_var = f.yaw_var + self.params.heading_sigma_rad**2
        self.heading_offset_t_s = t_s

    def _heading_body(self, t_s: float) -> tuple[float, float] | None:
        """(world yaw of the body, σ) from the attitude sensor now, or None when not known well enough."""
        p = self.params
        if not p.heading_prior or self.heading_offset_rad is None:
            return None
        age = t_s - self.heading_t_s
        if not -p.heading_lag_s <= age <= p.heading_max_age_s:
            return None
        yaw = geometry.wrap_angle(self.heading_imu_rad + self.heading_offset_rad)
        var = (
            self._offset_var(t_s)
            + p.heading_sigma_rad**2
            + (self.heading_rate_radps * (abs(age) + p.heading_lag_s)) ** 2
        )
        sigma = math.sqrt(var)
        return None if sigma > p.heading_max_sigma_rad else (yaw, sigma)

    def _apply_heading(self, heading: tuple[float, float] | None) -> None:
        """Each new heading reading once into the filter's yaw."""
        if heading is not None and self.heading_t_s > self._heading_used_t_s:
            self._heading_used_t_s = self.heading_t_s
            self._f().update_yaw(heading[0], heading[1])

    def _offset_var(self, t_s: float) -> float:
        """The variance of the sensor-to-world yaw offset at ``t_s`` (its random walk since it was fixed)."""
        return self.heading_offset_var + self.params.heading_walk_rad_sqrt_s**2 * max(
            0.0, t_s - self.heading_offset_t_s
        )

    def _fix_heading_offset(self, t_s: float, prior_rad: float, res: VoResult) -> None:
        """A VO pose's own heading (its pixels and tilt, the prior taken out) measures the offset."""
        if (
            res.heading_img is None
            or res.T_world_camera is None
            or res.rotation_only
            or self.heading_offset_rad is None
        ):
            return
        psi_img, var_img = res.heading_img
        if not math.isfinite(var_img):
            return
        innovation = geometry.wrap_angle(psi_img - prior_rad)
        P = self._offset_var(t_s)
        S = P + var_img + self.params.heading_sigma_rad**2
        if innovation * innovation > 9.0 * S:
            return
        k = P / S
        self.heading_offset_rad = geometry.wrap_angle(self.heading_offset_rad + k * innovation)
        self.heading_offset_var, self.heading_offset_t_s = (1.0 - k) * P, t_s
        self.heading_offset_fixes += 1

    def set_range(self, t_s: float, tof_m: float) -> None:
        """The downward range finder while flying (DroneState.tof_m), levelled by the attitude: the
        drone is at least this high. Readings of 0.2 m and less (the Tello's "too close / no echo"
        value is 0.1 m) and NaN bound nothing."""
        if math.isfinite(tof_m) and tof_m > 0.2:
            self.range_m = tof_m * math.cos(self.roll_rad) * math.cos(self.pitch_rad)
            self.range_t_s = t_s
        else:
            self.range_m = math.nan

    def set_height(self, t_s: float, height_m: float) -> None:
        """The drone's height reading above its take-off point while flying (DroneState.height_m)."""
        if math.isfinite(height_m):
            self.height_m, self.height_t_s = height_m, t_s

    def _height_z(self) -> float | None:
        """The body's world z the height reading gives now (a reading at most ``range_max_age_s`` old,
        carried on by the filter's vertical speed), or None."""
        if self.height_ref_m is None or not math.isfinite(self.height_m):
            return None
        age = self.t_s - self.height_t_s
        if not 0.0 <= age <= self.range_max_age_s:
            return None
        return self.height_ref_m + self.height_m + float(self._f().velocity[2]) * age

    def _height_check(self, t_s: float, res: VoResult) -> None:
        """Drop the take-off height when the gate has refused every VO position for ``height_distrust_s``."""
        if res.T_world_camera is not None and not res.rotation_only:
            self._height_refusing_since_t_s = None
        elif self.vo.height_camera_m is not None and self.vo.height_refusals > self._height_refusals_seen:
            if self._height_refusing_since_t_s is None:
                self._height_refusing_since_t_s = t_s
            elif t_s - self._height_refusing_since_t_s >= self.height_distrust_s:
                log.warning(
                    "the height gate refused every VO pose for %.1f s: the take-off height is dropped",
                    t_s - self._height_refusing_since_t_s,
                )
                self.height_ref_m, self._height_refusing_since_t_s = None, None
                self.height_dropped += 1
        self._height_refusals_seen = self.vo.height_refusals

    def landed(self) -> None:
        """The drone is on the ground again: its next take-off point is not known (a new hand-over sets it)."""
        self.height_ref_m = None
        self.height_m = math.nan

    def _apply_height(self) -> None:
        """Each new height reading once into the filter, as a measurement of z."""
        z = self._height_z()
        if z is not None and self.height_t_s > self._height_used_t_s:
            self._height_used_t_s = self.height_t_s
            if self._f().update_height(z):
                self.height_fixes += 1

    def _range_bound(self) -> float | None:
        if math.isfinite(self.range_m) and self.t_s - self.range_t_s <= self.range_max_age_s:
            return self.range_m
        return None

    def _apply_range(self) -> None:
        z_min = self._range_bound()
        if z_min is not None and self._f().update_height_above(z_min):
            self.range_fixes += 1

    def _f(self) -> DroneFilter:
        if self.filter is None:
            raise RuntimeError("DroneTracker used before handover()")
        return self.filter

    # -- per frame --------------------------------------------------------------------------------
    def predicted_T_world_body(self) -> F64:
        f = self._f()
        p = f.position
        return geometry.body_pose(float(p[0]), float(p[1]), float(p[2]), f.yaw, self.pitch_rad, self.roll_rad)

    def _predict(self, t_s: float) -> None:
        f = self._f()
        dt = t_s - self.t_s
        if dt <= 0:
            return
        u = np.zeros(3)
        dyaw = 0.0
        if self.motion is not None:
            frac = self.motion.progress(t_s)
            u = self.motion.world_displacement(frac) - self.motion.world_displacement(self._motion_frac)
            # never predict beyond the commanded amount from where the estimate already is: the
            # profile's timing is a guess, the estimate (VO) knows how far the drone got
            total = self.motion.world_displacement(1.0)
            n2 = float(total @ total)
            if n2 > 0:
                done = float((f.position - self.motion.start_m) @ total) / n2
                step = float(u @ total) / n2
                if step > 0:
                    u = u * max(0.0, min(step, 1.0 - done)) / step
            dyaw = self.motion.yaw_rad * (frac - self._motion_frac)
            self._motion_frac = frac
            if frac >= 1.0:
                self.motion = None
        f.predict(dt, u, dyaw)
        self.t_s = t_s

    def on_drone_frame(self, t_s: float, image: npt.NDArray[np.uint8]) -> Estimate:
        f = self._f()
        self._predict(t_s)
        T_pred_wc = self.predicted_T_world_body() @ self.T_body_camera
        # the pure-rotation fallback's model is wrong while a translation is commanded
        translating = self.motion is not None and float(np.linalg.norm(self.motion.displacement_body_m)) > 0
        z_body = self._height_z()
        heading = self._heading_body(t_s)
        heading_camera = None
        if heading is not None:
            p = f.position
            T_h = geometry.body_pose(float(p[0]), float(p[1]), float(p[2]), heading[0], self.pitch_rad, self.roll_rad)
            heading_camera = (camera_heading(T_h @ self.T_body_camera), heading[1])
        res = self.vo.step(
            image,
            T_pred_wc,
            self.depth_provider,
            self.render_provider,
            allow_rotation_only=not translating,
            sigma_pred_m=geometry.position_sigma_m(f.position_cov),
            tilt_known=self.attitude_known,
            t_s=t_s,
            height_camera_m=None if z_body is None else z_body + float(T_pred_wc[2, 3] - f.position[2]),
            heading_camera=heading_camera,
        )
        self._height_check(t_s, res)
        if heading_camera is not None:
            self._fix_heading_offset(t_s, heading_camera[0], res)
        vo_used = False
        if res.T_world_camera is not None:
            T_wb = res.T_world_camera @ self.T_camera_body
            if res.rotation_only:
                f.update_vo(None, geometry.yaw_of(T_wb))
            elif res.reanchored:
                # anchors on the map agreed on a correction the estimate's σ refused: it was wrong
                f.reseat(T_wb[:3, 3], max(res.sigma_m, 0.01))
                f.update_vo(None, geometry.yaw_of(T_wb))
                self.reanchors += 1
                vo_used = True
            else:
                vo_used = f.update_vo(T_wb[:3, 3], geometry.yaw_of(T_wb), res.sigma_m)
        else:
            f.update_vo(None)
        self._apply_height()
        self._apply_heading(heading)
        self._apply_range()
        return self._estimate(res, vo_used, False)

    def on_rover_detection(self, t_s: float, position_world_m: npt.ArrayLike, depth_m: float) -> Estimate:
        f = self._f()
        self._predict(t_s)
        z = np.asarray(position_world_m, dtype=np.float64).reshape(3)
        z_min = self._range_bound()
        if z_min is not None and float(z[2]) < z_min - self.range_margin_m:
            # something on the floor, not the drone the range finder says is higher up
            self.detections_below_range += 1
            self._apply_range()
            return self._estimate(None, False, False)
        fp = f.params
        s = f.rover_sigma(depth_m)
        far = float(np.linalg.norm(z - f.position)) > max(fp.vo_fault_sigmas * s, fp.vo_fault_min_m)
        # the detections must agree with each other (one drone, moving slowly), not just be far
        if far and (not self._disagree or float(np.linalg.norm(z - self._disagree[-1])) < 4.0 * s + 0.05):
            self._disagree.append(z)
        else:
            self._disagree = [z] if far else []
        if len(self._disagree) >= fp.vo_fault_detections:
            # the estimate is confidently wrong (VO locked onto a wrong pose): re-seat it on the
            # rover's detection and make VO re-anchor from there, dropping its biased 3-D tracks
            self._disagree = []
            f.reseat(z, s)
            self.vo.forget_3d()
            self.reseats += 1
            return self._estimate(None, False, True)
        used = f.update_rover(z, depth_m)
        self._apply_range()
        return self._estimate(None, False, used)

    def estimate(self) -> Estimate:
        """The current estimate (no new measurement)."""
        return self._estimate(None, False, False)

    def _estimate(self, res: VoResult | None, vo_used: bool, rover_used: bool) -> Estimate:
        f = self._f()
        T = self.predicted_T_world_body()
        return Estimate(self.t_s, f.position, f.yaw, f.position_cov, f.yaw_var, res, vo_used, rover_used, f.lost, T)
