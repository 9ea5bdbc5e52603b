"""The simulated Tello: position-control locomotion (paper III.A), the Table I error model, hover
drift, ToF altimeter, ARS, battery, and the Tello SDK command semantics.

Locomotion: every move is a trapezoidal speed profile (accelerate / cruise / decelerate, Fig. 6)
followed by a short settle; the drone answers ``ok`` when it has settled. Attitude tilt is
``α · moving average of acceleration`` (exponential moving average, time constant
``accel_tau_s``): pitch for forward/back, roll for left/right, in the body frame.

Error model (Table I): a move of ``d`` is flown as ``d·(1 + s·e)``; ``e`` is drawn per move from a
Gamma distribution (coefficient of variation ``err_cv``) whose mean is the paper's figure for
that movement type and size (piecewise-linear between the table's sizes), times a per-unit bias
factor ``1 + N(0, unit_bias_sd)`` drawn once per drone from the seed. ``s`` is +1 for forward
(over-shoots only), −1 for backward (under-shoots only), and a per-unit sign for left, right, up,
down, cw and ccw. Translations also drift sideways (``N(0, 2 %)`` of the distance) and hover
drift (an Ornstein-Uhlenbeck velocity) acts all the time while flying.

The harder world's flight conditions (:class:`resight_sim.conditions.FlightConditions`, each off by
default): hover drift that grows with height and over low-texture floor, gusts, ground effect with the
final drop onto the surface, battery sag on climbs. They draw from their own random stream, so turning
one on leaves every other stream as it was.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt
from resight import vehicles
from resight.geometry import body_pose, inv_T, make_T, rpy_to_R, wrap_angle

from resight_sim import bodies
from resight_sim.conditions import FlightConditions, GroundEffect, thrust_ratio
from resight_sim.tello.protocol import Command, CommandError, parse

F64 = npt.NDArray[np.float64]

# Table I of the paper: mean single-action error, percent. Rotation sign: "Rotate 30 degrees" is
# counter-clockwise seen from above (ccw, positive yaw about z up), "-30" is clockwise (cw).
TABLE_I_PCT: dict[str, dict[float, float]] = {
    "forward": {0.5: 15.2, 1.0: 14.7},
    "back": {0.5: 15.3, 1.0: 13.8},
    "left": {0.5: 12.1, 1.0: 11.3},
    "right": {0.5: 13.2, 1.0: 11.3},
    "ccw": {30.0: 9.2, 45.0: 7.9, 90.0: 8.6},
    "cw": {30.0: 8.9, 45.0: 8.4, 90.0: 9.5},
    "up": {0.5: 8.0},  # not in Table I: our assumption
    "down": {0.5: 8.0},  # not in Table I: our assumption
    "go": {0.5: 12.0},  # not in Table I: between the lateral and forward figures
}


def table_pct(kind: str, amount: float) -> float:
    """Paper error (percent) of a movement type at a size (m or degrees), piecewise-linear, clamped."""
    tab = TABLE_I_PCT[kind]
    xs = sorted(tab)
    return float(np.interp(amount, xs, [tab[x] for x in xs]))


@dataclass(frozen=True)
class DroneParams:
    max_speed_mps: float = 1.0
    accel_mps2: float = 1.5
    yaw_rate_radps: float = math.radians(75.0)
    yaw_accel_radps2: float = math.radians(200.0)
    settle_s: float = 0.35
    takeoff_spinup_s: float = 1.2
    takeoff_height_m: float = vehicles.DRONE_TAKEOFF_HEIGHT_M
    takeoff_speed_mps: float = 0.5
    land_speed_mps: float = 0.4
    alpha_rad_per_mps2: float = 0.10  # tilt = α · MA(acceleration)
    accel_tau_s: float = 0.25
    drift_sd_mps: float = 0.006  # steady-state hover-drift speed
    drift_tau_s: float = 2.0
    yaw_drift_sd_radps: float = math.radians(0.1)
    err_cv: float = 0.1
    unit_bias_sd: float = 0.03
    cross_track_sd: float = 0.02
    tof_noise_m: float = 0.01
    tof_max_m: float = 8.0
    ars_noise_rad: float = math.radians(0.3)
    gyro_walk_radps: float = math.radians(0.02)
    battery_drain_flying_pct_s: float = 100.0 / 780.0  # about 13 minutes of flight
    battery_drain_idle_pct_s: float = 0.005
    auto_land_s: float = 15.0
    rc_speed_mps: float = 1.0  # rc 100
    rc_yaw_radps: float = math.radians(100.0)


@dataclass
class DroneUnit:
    """Per-unit character: bias factors and error signs, drawn once from the seed."""

    scale: dict[str, float]
    sign: dict[str, int]

    @classmethod
    def draw(cls, rng: np.random.Generator, bias_sd: float) -> DroneUnit:
        scale = {k: float(max(0.5, 1.0 + rng.normal(0.0, bias_sd))) for k in TABLE_I_PCT}
        sign = {k: (1 if rng.random() < 0.5 else -1) for k in TABLE_I_PCT}
        sign["forward"], sign["back"] = 1, -1
        return cls(scale, sign)

    def relative_error(self, kind: str, amount: float, rng: np.random.Generator, cv: float) -> float:
        mean = table_pct(kind, amount) / 100.0 * self.scale[kind]
        k = 1.0 / (cv * cv)
        return self.sign[kind] * mean * float(rng.gamma(k, 1.0 / k))


class Profile:
    """Trapezoidal (or triangular) 1-D motion over ``dist`` with speed and acceleration limits."""

    def __init__(self, dist: float, vmax: float, amax: float) -> None:
        self.dist = abs(dist)
        self.amax = amax
        if self.dist <= vmax * vmax / amax:
            self.ta = math.sqrt(self.dist / amax)
            self.vp = amax * self.ta
            self.tc = 0.0
        else:
            self.ta = vmax / amax
            self.vp = vmax
            self.tc = (self.dist - vmax * self.ta) / vmax
        self.T = 2 * self.ta + self.tc

    def s(self, t: float) -> float:
        if t <= 0:
            return 0.0
        if t >= self.T:
            return self.dist
        if t < self.ta:
            return 0.5 * self.amax * t * t
        s1 = 0.5 * self.amax * self.ta * self.ta
        if t < self.ta + self.tc:
            return s1 + self.vp * (t - self.ta)
        td = self.T - t
        return self.dist - 0.5 * self.amax * td * td


@dataclass
class Segment:
    kind: str  # "move" | "yaw" | "hold" | "descend"
    profile: Profile | None = None
    unit: F64 = field(default_factory=lambda: np.zeros(3))
    yaw_sign: float = 0.0
    duration_s: float = 0.0
    t: float = 0.0
    done_s: float = 0.0  # progress already applied


class WorldLike(Protocol):
    def cast_rays_bodies(
        self, origins: npt.ArrayLike, directions: npt.ArrayLike, exclude: tuple[str, ...] = ()
    ) -> tuple[F64, list[str]]: ...


class DroneModel:
    """One drone. ``T_world_body`` is the truth; the SDK sees it only through the state string."""

    def __init__(
        self,
        drone_id: str,
        world: WorldLike,
        rng: np.random.Generator,
        rover_pose: Callable[[str], F64],
        params: DroneParams | None = None,
        flight: FlightConditions | None = None,
        conditions_rng: np.random.Generator | None = None,
    ) -> None:
        self.drone_id = drone_id
        self.name = f"drone/{drone_id}"
        self.world = world
        self.rng = rng
        self.p = params or DroneParams()
        self.unit = DroneUnit.draw(rng, self.p.unit_bias_sd)
        self._rover_pose = rover_pose
        self.pos = np.zeros(3)
        self.yaw = 0.0
        self.vel = np.zeros(3)
        self.pitch = 0.0  # rad, positive = nose down (rotation about body y)
        self.roll = 0.0  # rad, positive = right side down (rotation about body x)
        self._acc_ma = np.zeros(3)  # body-frame moving average of acceleration
        self._drift_v = np.zeros(3)
        self._yaw_drift = 0.0
        self.flying = False
        self.motors_on = False
        self.seated_on: str | None = None
        self._T_base_body: F64 | None = None
        self.segments: list[Segment] = []
        self._pending_ok = False  # a manoeuvre is running and owes an answer
        self._reply: str | None = None
        self._rc = np.zeros(4)
        self.speed_cmps = 100.0
        self.battery_pct = float(100.0 - rng.uniform(0.0, 8.0))
        self.flight_time_s = 0.0
        self.last_cmd_s = 0.0
        self.t_s = 0.0
        self.sdk_mode = False
        self._yaw0 = 0.0  # ARS heading reference (power-on)
        self._gyro_bias = 0.0
        self._takeoff_z = 0.0
        self._temp = 60.0 + rng.uniform(0, 3)
        self.last_move: dict[str, float] | None = None  # for evaluation: commanded vs flown
        self._acc_body = np.zeros(3)
        self._rc_v = np.zeros(3)
        # the harder world's flight conditions, on their own random stream
        self.flight = flight or FlightConditions()
        self._crng = conditions_rng if conditions_rng is not None else np.random.default_rng([0, 50])
        self._gust: tuple[float, float, float, float, float] | None = None  # (t0, cos, sin, peak, duration)
        self._next_gust_s: float | None = None
        self._ge_v = np.zeros(3)  # sideways speed from ground effect
        self._sag_pct = 0.0  # the reported battery's sag while climbing
        self.drift_sd_now_mps = 0.0  # the hover drift's steady-state speed where the drone is (tests, evaluation)
        self.ground_push_mps2 = 0.0  # the ground effect's sideways acceleration now

    # --- placement ----------------------------------------------------------------------
    def seat_on(self, rover_name: str, T_base_body: F64) -> None:
        """Put the landed drone on a rover (moves with it until take-off)."""
        self.seated_on = rover_name
        self._T_base_body = T_base_body.copy()
        T = self._rover_pose(rover_name) @ T_base_body
        self._set_from_T(T)
        self._yaw0 = self.yaw

    def place(self, x: float, y: float, z: float, yaw_rad: float) -> None:
        """Put the landed drone somewhere (its belly at z)."""
        self.seated_on = None
        self._T_base_body = None
        self.pos = np.array([x, y, z + bodies.DRONE_HALF_H_M])
        self.yaw = yaw_rad
        self._yaw0 = yaw_rad

    def _set_from_T(self, T: F64) -> None:
        self.pos = T[:3, 3].copy()
        self.yaw = math.atan2(T[1, 0], T[0, 0])

    @property
    def T_world_body(self) -> F64:
        return make_T(rpy_to_R(self.roll, self.pitch, self.yaw), self.pos)

    @property
    def T_world_camera(self) -> F64:
        from resight.geometry import camera_from_body

        return camera_from_body(self.T_world_body, bodies.DRONE_CAMERA_IN_BODY_M)

    @property
    def busy(self) -> bool:
        return bool(self.segments)

    @property
    def awaiting_reply(self) -> bool:
        """A manoeuvre is running and its ``ok`` has not been produced yet."""
        return self._pending_ok

    @property
    def battery_reported_pct(self) -> float:
        """What the firmware reports: the charge less the sag of a climb (BATTERY_SAG)."""
        return max(0.0, self.battery_pct - self._sag_pct)

    # --- sensors ---------------------------------------------------------------------------
    def tof_hit(self) -> tuple[float, str]:
        """Truth distance (m) from the ToF sensor straight down (body −z) and what it hits."""
        T = self.T_world_body
        inset = 0.005  # cast from just inside the belly (the drone's own body is excluded)
        o = T[:3, :3] @ (np.asarray(bodies.TOF_IN_BODY_M) + (0.0, 0.0, inset)) + T[:3, 3]
        d = -T[:3, 2]
        dist, names = self.world.cast_rays_bodies(o[None, :], d[None, :], exclude=(self.name,))
        return float(dist[0]) - inset, names[0]

    def tof_m(self) -> float:
        """The altimeter reading in metres (noisy; the firmware floor is 0.1 m; inf beyond range)."""
        d, _ = self.tof_hit()
        if not math.isfinite(d) or d > self.p.tof_max_m:
            return math.inf
        return max(0.1, d + float(self.rng.normal(0.0, self.p.tof_noise_m)))

    def _tof_cm(self) -> int:
        m = self.tof_m()
        return 6553 if not math.isfinite(m) else int(round(m * 100))

    def _ars(self) -> tuple[int, int, int]:
        n = self.p.ars_noise_rad
        pitch_up = -self.pitch + self.rng.normal(0, n)
        roll_right = self.roll + self.rng.normal(0, n)
        yaw_cw = -wrap_angle(self.yaw - self._yaw0 + self._gyro_bias) + self.rng.normal(0, n)
        return (
            int(round(math.degrees(pitch_up))),
            int(round(math.degrees(roll_right))),
            int(round(math.degrees(wrap_angle(yaw_cw)))),
        )

    def _height_cm(self) -> int:
        if not self.flying:
            return 0
        return int(round((self.pos[2] - bodies.DRONE_HALF_H_M - self._takeoff_z) * 100))

    def state_string(self) -> str:
        """The Tello SDK 2.0 state text (no mission pads: mid −2, x/y/z −200)."""
        pitch, roll, yaw = self._ars()
        c, s = math.cos(self._yaw0), math.sin(self._yaw0)
        # velocity in the power-on heading frame: x forward, y right, z down; dm/s
        vx = c * self.vel[0] + s * self.vel[1]
        vy = s * self.vel[0] - c * self.vel[1]
        vz = -self.vel[2]
        a = self._acc_body
        g = 9.80665
        agx = a[0] / g * 1000 + self.rng.normal(0, 5)
        agy = -a[1] / g * 1000 + self.rng.normal(0, 5)
        agz = -(a[2] + g) / g * 1000 + self.rng.normal(0, 5)
        templ = int(self._temp)
        baro = 100.0 + self.pos[2] + self.rng.normal(0, 0.05)
        return (
            f"mid:-2;x:-200;y:-200;z:-200;mpry:0,0,0;pitch:{pitch};roll:{roll};yaw:{yaw};"
            f"vgx:{int(round(vx * 10))};vgy:{int(round(vy * 10))};vgz:{int(round(vz * 10))};"
            f"templ:{templ};temph:{templ + 2};tof:{self._tof_cm()};h:{self._height_cm()};"
            f"bat:{int(self.battery_reported_pct)};baro:{baro:.2f};time:{int(self.flight_time_s)};"
            f"agx:{agx:.2f};agy:{agy:.2f};agz:{agz:.2f};\r\n"
        )

    # --- commands ---------------------------------------------------------------------------
    def send(self, text: str) -> str | None:
        """Handle one SDK command; returns the immediate reply (reads, errors, settings), or
        None for a manoeuvre (its ``ok`` comes through ``pop_reply`` when it ends) and for
        commands the firmware never answers (rc, emergency, reboot)."""
        try:
            cmd = parse(text)
        except CommandError as exc:
            return exc.reply
        self.last_cmd_s = self.t_s
        return self._execute(cmd)

    def pop_reply(self) -> str | None:
        r, self._reply = self._reply, None
        return r

    def _read(self, name: str) -> str:
        pitch, roll, yaw = self._ars()
        tof = self.tof_m()
        a = self._acc_body
        g = 9.80665
        return {
            "speed?": f"{self.speed_cmps:.1f}",
            "battery?": f"{int(self.battery_reported_pct)}",
            "time?": f"{int(self.flight_time_s)}s",
            "wifi?": "90",
            "sdk?": "20",
            "sn?": f"0TQZS1M{int(self.drone_id) if self.drone_id.isdigit() else 0:05d}",
            "height?": f"{max(0, int(round(self._height_cm() / 10)))}dm",
            "temp?": f"{int(self._temp)}~{int(self._temp) + 2}C",
            "attitude?": f"pitch:{pitch};roll:{roll};yaw:{yaw};",
            "baro?": f"{100.0 + self.pos[2] + self.rng.normal(0, 0.05):.6f}",
            "acceleration?": (
                f"agx:{a[0] / g * 1000:.2f};agy:{-a[1] / g * 1000:.2f};agz:{-(a[2] + g) / g * 1000:.2f};"
            ),
            "tof?": f"{int(round(tof * 1000)) if math.isfinite(tof) else 8190}mm",
            "active?": "ok",
            "hardware?": "TELLO",
        }[name]

    def _execute(self, cmd: Command) -> str | None:
        n = cmd.name
        if n.endswith("?"):
            return self._read(n)
        if n == "command":
            self.sdk_mode = True
            return "ok"
        if n in (
            "streamon",
            "streamoff",
            "keepalive",
            "mon",
            "moff",
            "wifi",
            "ap",
            "port",
            "motoron",
            "motoroff",
            "setfps",
            "setresolution",
            "setbitrate",
            "downvision",
            "mdirection",
        ):
            if n == "motoron" and not self.flying:
                self.motors_on = True
            if n == "motoroff" and not self.flying:
                self.motors_on = False
            return "ok"
        if n == "speed":
            self.speed_cmps = float(cmd.args[0])
            return "ok"
        if n == "emergency":
            self._emergency()
            return None
        if n == "reboot":
            self._emergency()
            self.sdk_mode = False
            return None
        if n == "rc":
            if self.flying and not self.segments:
                self._rc = np.asarray(cmd.args, np.float64) / 100.0
            return None
        if n == "stop":
            if self.flying:
                self.segments = []
                self._rc[:] = 0
                if self._pending_ok:
                    self._pending_ok = False
            return "ok"
        if n in ("takeoff", "throwfly"):
            if self.flying:
                return "error"
            if self.battery_pct < 10:
                return "error"
            self._start_takeoff()
            return None
        if not self.flying:
            return "error Motor stop"
        if n == "land":
            self.segments = [Segment("descend")]
            self._pending_ok = True
            self._rc[:] = 0
            return None
        if self.segments:
            return "error"
        self._rc[:] = 0
        if n in ("up", "down", "left", "right", "forward", "back"):
            self._start_translation(n, cmd.args[0] / 100.0)
        elif n in ("cw", "ccw"):
            self._start_rotation(n, float(cmd.args[0]))
        elif n == "go":
            x, y, z, s = cmd.args
            self._start_go([(x, y, z)], s)
        elif n == "curve":
            x1, y1, z1, x2, y2, z2, s = cmd.args
            self._start_go([(x1, y1, z1), (x2 - x1, y2 - y1, z2 - z1)], s)
        elif n == "flip":
            self.segments = [Segment("hold", duration_s=1.2)]
        else:
            return "error"
        self.segments.append(Segment("hold", duration_s=self.p.settle_s))
        self._pending_ok = True
        return None

    # --- manoeuvres ---------------------------------------------------------------------
    def _body_axes(self) -> tuple[F64, F64, F64]:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([c, s, 0.0]), np.array([-s, c, 0.0]), np.array([0.0, 0.0, 1.0])

    def _cruise(self) -> float:
        return min(self.p.max_speed_mps, self.speed_cmps / 100.0)

    def _start_translation(self, kind: str, dist_m: float) -> None:
        fwd, left, up = self._body_axes()
        axis = {"forward": fwd, "back": -fwd, "left": left, "right": -left, "up": up, "down": -up}[kind]
        e = self.unit.relative_error(kind, dist_m, self.rng, self.p.err_cv)
        flown = dist_m * (1.0 + e)
        sag = self.flight.sag
        if sag is not None and kind == "up":
            flown *= 1.0 - sag.climb_short  # the battery sags on the climb: it falls short
        side = np.cross(up, axis) if kind not in ("up", "down") else fwd
        lateral = float(self.rng.normal(0.0, self.p.cross_track_sd)) * dist_m
        vec = axis * flown + side * lateral
        d = float(np.linalg.norm(vec))
        self.last_move = {"commanded": dist_m, "flown": flown, "lateral": lateral}
        self.segments = [Segment("move", Profile(d, self._cruise(), self.p.accel_mps2), unit=vec / d)]

    def _start_rotation(self, kind: str, deg: float) -> None:
        e = self.unit.relative_error(kind, deg, self.rng, self.p.err_cv)
        flown = math.radians(deg) * (1.0 + e)
        self.last_move = {"commanded": math.radians(deg), "flown": flown, "lateral": 0.0}
        self.segments = [
            Segment(
                "yaw",
                Profile(flown, self.p.yaw_rate_radps, self.p.yaw_accel_radps2),
                yaw_sign=1.0 if kind == "ccw" else -1.0,
            )
        ]

    def _start_go(self, legs: list[tuple[int, int, int]], speed_cmps: int) -> None:
        fwd, left, up = self._body_axes()
        self.segments = []
        for x, y, z in legs:
            vec = (fwd * x + left * y + up * z) / 100.0
            d = float(np.linalg.norm(vec))
            if d < 1e-6:
                continue
            e = abs(self.unit.relative_error("go", d, self.rng, self.p.err_cv))
            vec = vec * (1.0 + e)
            d = float(np.linalg.norm(vec))
            self.segments.append(
                Segment(
                    "move",
                    Profile(d, min(self.p.max_speed_mps, speed_cmps / 100.0), self.p.accel_mps2),
                    unit=vec / d,
                )
            )

    def _start_takeoff(self) -> None:
        self.motors_on = True
        self.flying = True
        _, hit = self.tof_hit()
        self._takeoff_z = self.pos[2] - bodies.DRONE_HALF_H_M
        h = self.p.takeoff_height_m + float(self.rng.normal(0.0, 0.03))
        if self.flight.sag is not None:
            h *= 1.0 - self.flight.sag.climb_short
        self.segments = [
            Segment("hold", duration_s=self.p.takeoff_spinup_s),
            Segment("move", Profile(h, self.p.takeoff_speed_mps, 0.8), unit=np.array([0.0, 0.0, 1.0])),
            Segment("hold", duration_s=0.6),
        ]
        self._pending_ok = True

    def _emergency(self) -> None:
        self.segments = []
        self._pending_ok = False
        self._rc[:] = 0
        if self.flying:
            self.flying = False
            self.motors_on = False
            self._touch_down(free_fall=True)
        self.motors_on = False

    def _touch_down(self, free_fall: bool = False) -> None:
        """Rest on whatever is below; attach to a rover when it is the rover."""
        self.pitch = self.roll = 0.0
        d, hit = self.tof_hit()
        if math.isfinite(d):
            self.pos[2] -= d
        self.vel[:] = 0
        self._drift_v[:] = 0
        self._ge_v[:] = 0
        self._gust = None
        self.flying = False
        self.motors_on = False
        if hit.startswith("rover/"):
            self.seated_on = hit
            self._T_base_body = inv_T(self._rover_pose(hit)) @ self.T_world_body
        else:
            self.seated_on = None
            self._T_base_body = None

    # --- time -------------------------------------------------------------------------------
    def step(self, dt: float, t_s: float) -> None:
        self.t_s = t_s
        p = self.p
        prev_pos = self.pos.copy()
        prev_vel = self.vel.copy()
        if not self.flying:
            if self.seated_on is not None and self._T_base_body is not None:
                self._set_from_T(self._rover_pose(self.seated_on) @ self._T_base_body)
            self.battery_pct = max(0.0, self.battery_pct - p.battery_drain_idle_pct_s * dt)
            self._temp = min(85.0, self._temp + 0.002 * dt)
            self._update_motion(prev_pos, prev_vel, dt)
            return
        if self.seated_on is not None and self.segments and self.segments[0].kind != "hold":
            self.seated_on = None  # lifted off the deck
            self._T_base_body = None
        if self.seated_on is not None and self._T_base_body is not None:
            # spinning up on the deck: still carried by the rover
            self._set_from_T(self._rover_pose(self.seated_on) @ self._T_base_body)
            self._advance_segments(dt)
        else:
            self._advance_segments(dt)
            if not self.segments and self.flying:
                self._apply_rc(dt)
            if self.flying:
                self._drift(dt)
                self._gusts(dt)
                self._ground_push(dt)
                self._floor_clamp()
        if self.flying:
            self.flight_time_s += dt
            drain = p.battery_drain_flying_pct_s * dt
            sag = self.flight.sag
            if sag is not None and dt > 0:
                climb = max(0.0, (self.pos[2] - prev_pos[2]) / dt)
                drain *= 1.0 + sag.drain_per_mps * climb
                k = 1.0 - math.exp(-dt / sag.sag_tau_s)
                self._sag_pct += (sag.sag_pct_per_mps * climb - self._sag_pct) * k
            self.battery_pct = max(0.0, self.battery_pct - drain)
            self._temp = min(90.0, self._temp + 0.01 * dt)
        elif self._sag_pct > 0:
            self._sag_pct = 0.0
        self._update_motion(prev_pos, prev_vel, dt)
        if self.flying and not self.segments and (t_s - self.last_cmd_s > p.auto_land_s or self.battery_pct < 3):
            self.segments = [Segment("descend")]  # safety auto-land: nobody is owed an answer
        if self._pending_ok and not self.segments:
            self._pending_ok = False
            self._reply = "ok"

    def _advance_segments(self, dt: float) -> None:
        remaining = dt
        while self.segments and remaining > 0:
            seg = self.segments[0]
            if seg.kind == "descend":
                d, _ = self.tof_hit()
                speed = self.p.land_speed_mps
                ge = self.flight.ground
                if ge is not None and math.isfinite(d):
                    if d <= ge.cut_m:  # the firmware cuts the motors: the final drop
                        self.segments.pop(0)
                        self._final_drop(ge, d)
                        return
                    ratio = float(np.mean(self._rotor_ratios(ge)[0]))
                    speed /= 1.0 + ge.cushion * (ratio - 1.0)  # the ground cushions the descent
                step = speed * remaining
                if not math.isfinite(d) or d > step:
                    self.pos[2] -= step
                    return
                self.segments.pop(0)
                self._touch_down()
                return
            if seg.kind == "hold":
                use = min(remaining, seg.duration_s - seg.t)
                seg.t += use
                remaining -= use
                if seg.t >= seg.duration_s - 1e-12:
                    self.segments.pop(0)
                continue
            assert seg.profile is not None
            use = min(remaining, seg.profile.T - seg.t)
            seg.t += use
            remaining -= use
            s = seg.profile.s(seg.t)
            ds = s - seg.done_s
            seg.done_s = s
            if seg.kind == "move":
                self.pos = self.pos + seg.unit * ds
            else:
                self.yaw = wrap_angle(self.yaw + seg.yaw_sign * ds)
            if seg.t >= seg.profile.T - 1e-12:
                self.segments.pop(0)

    def _apply_rc(self, dt: float) -> None:
        lr, fb, ud, yw = self._rc
        fwd, left, up = self._body_axes()
        v_cmd = (fwd * fb - left * lr + up * ud) * self.p.rc_speed_mps
        # first-order lag towards the commanded velocity
        k = 1.0 - math.exp(-dt / 0.3)
        self._rc_v = self._rc_v + (v_cmd - self._rc_v) * k
        self.pos = self.pos + self._rc_v * dt
        self.yaw = wrap_angle(self.yaw - yw * self.p.rc_yaw_radps * dt)

    def _drift_sd(self) -> tuple[float, float]:
        """The hover drift's steady-state speed and time constant here: HOVER_DRIFT grows it with the height
        over the surface below and over low-texture floor (the downward vision loses hold)."""
        drift = self.flight.drift
        if drift is None:
            return self.p.drift_sd_mps, self.p.drift_tau_s
        d, name = self.tof_hit()
        h = d if math.isfinite(d) else 3.0
        low = 0.0
        contrast_at = getattr(self.world, "floor_contrast", None)
        below_z = self.pos[2] - bodies.DRONE_HALF_H_M - h
        if contrast_at is not None and name == "" and abs(below_z) < 0.02:
            low = min(1.0, max(0.0, 1.0 - float(contrast_at(self.pos[0], self.pos[1])) / drift.contrast_ref))
        sd = drift.sd_mps * (1.0 + drift.per_m * h) * (1.0 + drift.low_texture_gain * low)
        return sd, drift.tau_s

    def _drift(self, dt: float) -> None:
        p = self.p
        sd, tau = self._drift_sd()
        self.drift_sd_now_mps = sd
        a = math.exp(-dt / tau)
        self._drift_v = self._drift_v * a + self.rng.normal(0.0, sd * math.sqrt(1 - a * a), 3)
        self._drift_v[2] *= 0.3
        self.pos = self.pos + self._drift_v * dt
        self._yaw_drift = self._yaw_drift * a + float(self.rng.normal(0, p.yaw_drift_sd_radps * math.sqrt(1 - a * a)))
        self.yaw = wrap_angle(self.yaw + self._yaw_drift * dt)
        self._gyro_bias += float(self.rng.normal(0.0, p.gyro_walk_radps * math.sqrt(dt)))

    def _gusts(self, dt: float) -> None:
        """GUSTS: half-sine velocity pulses, horizontal, in random directions at Poisson times."""
        g = self.flight.gust
        if g is None:
            return
        t = self.t_s
        if self._next_gust_s is None:
            self._next_gust_s = t + float(self._crng.exponential(1.0 / g.rate_per_s))
        if self._gust is None and t >= self._next_gust_s:
            ang = float(self._crng.uniform(-math.pi, math.pi))
            peak = g.peak_mps * float(self._crng.uniform(0.5, 1.0))
            self._gust = (t, math.cos(ang), math.sin(ang), peak, g.duration_s)
            self._next_gust_s = t + g.duration_s + float(self._crng.exponential(1.0 / g.rate_per_s))
        if self._gust is not None:
            t0, c, s, peak, dur = self._gust
            if t - t0 >= dur:
                self._gust = None
                return
            v = peak * math.sin(math.pi * (t - t0) / dur)
            self.pos = self.pos + np.array([c, s, 0.0]) * v * dt

    def gust_speed_mps(self) -> F64:
        """The gust's velocity now (zero between gusts)."""
        if self._gust is None:
            return np.zeros(3)
        t0, c, s, peak, dur = self._gust
        return np.array([c, s, 0.0]) * peak * math.sin(math.pi * min(1.0, (self.t_s - t0) / dur))

    def _rotor_ratios(self, ge: GroundEffect) -> tuple[F64, F64]:
        """Each rotor's thrust in ground effect over out of it (Cheeseman & Bennett), from its own height
        over what is under it, and the rotors' horizontal directions from the body centre (world frame)."""
        T = self.T_world_body
        o = ge.rotor_offset_m
        local = np.array([[o, o], [o, -o], [-o, o], [-o, -o]])
        inset = 0.005
        z_belly = bodies.DRONE_HALF_H_M
        pts = np.column_stack([local, np.full(4, -z_belly + inset)])
        origins = pts @ T[:3, :3].T + T[:3, 3]
        down = np.broadcast_to(-T[:3, 2], (4, 3))
        dist, _ = self.world.cast_rays_bodies(origins, down, exclude=(self.name,))
        rotor_above_belly_m = 0.02  # the rotors turn about 2 cm above the belly
        z = np.where(np.isfinite(dist), dist - inset + rotor_above_belly_m, 10.0)
        dirs = local @ T[:2, :2].T
        dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
        return thrust_ratio(z, ge.rotor_radius_m), dirs

    def _ground_push(self, dt: float) -> None:
        """GROUND_EFFECT sideways: the rotors over a surface lift more, the drone tilts away from them and
        drifts towards the side with less surface under it (over the deck's edge); its position hold damps it."""
        ge = self.flight.ground
        if ge is None:
            return
        self._ge_v *= math.exp(-dt / 0.5)
        acc = self.ground_push()
        self.ground_push_mps2 = float(np.linalg.norm(acc))
        self._ge_v[:2] += acc * dt
        self.pos = self.pos + self._ge_v * dt

    def ground_push(self) -> F64:
        """The ground effect's sideways acceleration here (world x, y; m/s²): −push · g · Σ_i (ratio_i − 1)/4
        · (rotor i's direction), zero out of ground effect (more than 25 cm over the surface) or with
        GROUND_EFFECT off."""
        ge = self.flight.ground
        d, _ = self.tof_hit()
        if ge is None or not (math.isfinite(d) and d < 0.25):
            return np.zeros(2)
        ratios, dirs = self._rotor_ratios(ge)
        out: F64 = -ge.push * 9.80665 * ((ratios - 1.0)[:, None] * dirs).sum(axis=0) / 4.0
        return out

    def _final_drop(self, ge: GroundEffect, h_m: float) -> None:
        """The motors cut ``h_m`` over the surface: the drone falls, keeping its sideways speed, and slides
        a little on contact; then it rests on whatever is under it (maybe the floor past the deck's edge)."""
        t_fall = math.sqrt(2.0 * max(h_m, 0.0) / 9.80665)
        v = self._drift_v + self._ge_v + self.gust_speed_mps()
        slide = self._crng.normal(0.0, ge.slide_sd_m, 2)
        self.pos[:2] = self.pos[:2] + v[:2] * t_fall + slide
        self._touch_down()

    def _floor_clamp(self) -> None:
        d, _ = self.tof_hit()
        if math.isfinite(d) and d < 0.02 and not (self.segments and self.segments[0].kind in ("hold", "descend")):
            self.pos[2] += 0.02 - d

    def _update_motion(self, prev_pos: F64, prev_vel: F64, dt: float) -> None:
        if dt <= 0:
            return
        self.vel = (self.pos - prev_pos) / dt
        acc = (self.vel - prev_vel) / dt
        if not self.flying:
            self.vel[:] = 0
            acc[:] = 0
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        acc_body = np.array([c * acc[0] + s * acc[1], -s * acc[0] + c * acc[1], acc[2]])
        k = 1.0 - math.exp(-dt / self.p.accel_tau_s)
        self._acc_ma = self._acc_ma + (acc_body - self._acc_ma) * k
        self._acc_body = self._acc_ma.copy()
        if self.flying:
            # Attitude = α · MovingAverage(acceleration): pitch for forward/back, roll for sideways
            self.pitch = self.p.alpha_rad_per_mps2 * float(self._acc_ma[0])
            self.roll = -self.p.alpha_rad_per_mps2 * float(self._acc_ma[1])
        else:
            self.pitch = self.roll = 0.0


def seated_pose(T_world_base: F64) -> F64:
    """Body pose of a drone seated on a rover at ``T_world_base``."""
    return T_world_base @ bodies.T_base_seat()


__all__ = [
    "DroneModel",
    "DroneParams",
    "DroneUnit",
    "Profile",
    "TABLE_I_PCT",
    "body_pose",
    "seated_pose",
    "table_pct",
]
