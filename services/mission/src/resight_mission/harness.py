"""The whole mission in lock-step with the simulator: the same cores as the live services.

Per step of ``dt_s`` simulated seconds: the simulator advances; the drone's camera frame goes to
the tracker's VO; every ``rover_every`` steps the rover's RGB-D frame goes to the rover-side
detector and, when it sees the drone, to the filter (eq. 5); the mission machine decides; its
drone commands are validated and turned into Tello SDK text by drone_link's own planner and sent
to the simulated drone exactly as the emulator would receive them. Truth is read only to score the
run (landing error, trajectory error), never by the estimators.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from resight import geometry
from resight.render import PointMap, render
from resight.v1 import drone_pb2, map_pb2, mission_pb2
from resight_drone_link import safety, tello_text
from resight_map_store.mapping import Decoded, MapBuilder
from resight_sim import bodies
from resight_sim.lockstep import SimConfig, Simulation
from resight_tracker.core import DroneTracker, Estimate, TrackerParams
from resight_tracker.detect import DroneDetector

from resight_mission.machine import Action, MissionConfig, MissionMachine, Observation, State, Waypoint
from resight_mission.preflight import PreflightResult, preflight

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]
Kind = drone_pb2.DroneCommand.Kind
MC = mission_pb2.MissionCommand.Kind

# Exploration profiles. "poster": up and over the tall cabinet to see the poster (Fig. 14);
# "short": out, up, take a scene, back (the landing experiment's sequence, Fig. 12); "none".
PROFILES: dict[str, tuple[tuple[Waypoint, ...], tuple[Waypoint, ...]]] = {
    "poster": (MissionConfig().explore, MissionConfig().return_path),
    "short": ((Waypoint(1.3, 0.0, 1.5, 0.0, capture=True),), ()),
    "none": ((), ()),
}


def mission_config(profile: str, **overrides: object) -> MissionConfig:
    if profile not in PROFILES:
        raise ValueError(f"unknown exploration profile {profile!r} (choose from {', '.join(PROFILES)})")
    explore, back = PROFILES[profile]
    fields: dict[str, object] = {"explore": explore, "return_path": back, "explore_enabled": bool(explore)}
    fields.update(overrides)
    return MissionConfig(**fields)  # type: ignore[arg-type]


@dataclass
class RunConfig:
    seed: int = 0
    profile: str = "short"
    dt_s: float = 1.0 / 15.0
    rover_every: int = 3  # rover RGB-D frames at dt·3 (5 Hz)
    drone_image_scale: float = 0.5  # the VO works at half resolution; render the truth there
    max_sim_s: float = 240.0
    map_frames: int = 3
    # The drone is put on its seat by hand (paper IV.A): seeded placement error, σ per axis / yaw.
    seat_sigma_m: float = 0.012
    seat_sigma_rad: float = math.radians(1.5)
    # failsafe injection (tests): (sim time, what)
    inject: tuple[tuple[float, str], ...] = ()
    mission: MissionConfig | None = None


@dataclass
class Sample:
    t_s: float
    state: str
    est_m: F64
    truth_m: F64
    rover_used: bool
    vo_used: bool


@dataclass
class RunResult:
    seed: int
    landed: bool
    landing_error_m: float  # horizontal, drone centre to deck centre; guard → 0.15
    on_guard: bool
    missed: bool
    landing_offset_m: tuple[float, float]  # in the deck frame (x forward, y left)
    states: list[dict[str, object]]
    duration_s: float
    wall_s: float
    preflight: PreflightResult | None
    samples: list[Sample] = field(default_factory=list)
    scene_rgb: U8 | None = None
    scene_render_rgb: U8 | None = None
    refused: str = ""
    seat_error_m: float = float("nan")


def T_body_camera() -> F64:
    return geometry.make_T(geometry.R_BODY_CAMERA, bodies.DRONE_CAMERA_IN_BODY_M)


def landing_score(sim: Simulation, drone_id: str) -> tuple[float, bool, bool, tuple[float, float]]:
    """(error_m, on_guard, missed, offset) of a drone at rest, from the simulator's truth.

    The error is the horizontal distance from the drone's centre to the deck's centre. A drone
    whose footprint overlaps a guard counts as 0.15 m (the paper's rule); one whose centre is off
    the 30 × 30 cm deck is a miss.
    """
    T_deck = sim.rover.T_world_base @ bodies.T_base_deck()
    p = (geometry.inv_T(T_deck) @ np.append(sim.drone(drone_id).T_world_body[:3, 3], 1.0))[:3]
    half = bodies.DECK_SIZE_M / 2
    inner = half - bodies.GUARD_THICK_M
    hx, hy = bodies.DRONE_SIZE_M[0] / 2, bodies.DRONE_SIZE_M[1] / 2
    missed = bool(abs(p[0]) > half or abs(p[1]) > half or p[2] < -0.05)
    on_guard = bool(not missed and (abs(p[0]) + hx > inner or abs(p[1]) + hy > inner))
    err = float(np.hypot(p[0], p[1]))
    if on_guard:
        err = max(err, 0.15)
    return err, on_guard, missed, (float(p[0]), float(p[1]))


class LockstepMission:
    """One seeded mission run: build the rover's map, pre-flight, fly the machine, score."""

    def __init__(
        self,
        cfg: RunConfig,
        sim: Simulation | None = None,
        drone_id: str = "0",
        mapper: MapBuilder | None = None,
        start_T_world_body: F64 | None = None,
    ) -> None:
        """One drone's mission. ``sim`` and ``mapper`` are shared when several drones take turns on
        the same rover; ``start_T_world_body`` is where the drone is known to wait when it does not
        start on the deck (the pre-flight search starts from there)."""
        self.cfg = cfg
        own = sim is None
        self.sim = sim if sim is not None else Simulation(SimConfig(seed=cfg.seed, drones=1))
        self.drone_id = drone_id
        self.rng = np.random.default_rng([cfg.seed, 99, int(drone_id)])
        self.start_T_world_body = start_T_world_body
        if own:
            self._place_by_hand()
        self.mapper = mapper if mapper is not None else MapBuilder(voxel_m=0.01)
        self.T_bc = T_body_camera()
        intr = self.sim.drone_intrinsics
        s = cfg.drone_image_scale
        self.vo_intr = geometry.scaled_intrinsics(intr, s)
        self.tracker = DroneTracker(
            geometry.K_of(self.vo_intr), bodies.DRONE_CAMERA_IN_BODY_M, TrackerParams(), seed=cfg.seed
        )
        self.tracker.depth_provider = self._depth_at
        self.tracker.render_provider = self._render_at
        self.detector = DroneDetector(geometry.K_of(self.sim.rover_intrinsics))
        self.machine = MissionMachine(cfg.mission or mission_config(cfg.profile), drone_id=drone_id)
        self.limits = safety.Limits(max_move_m=5.0)
        self.estimate: Estimate | None = None
        self._pending: str | None = None  # SDK text in flight
        self._hover_until: float | None = None
        self._outcome: str | None = None
        self._preflight: PreflightResult | None = None
        self._scene_sent: bool | None = None
        self._link_ok = True
        self.samples: list[Sample] = []
        self.scene_rgb: U8 | None = None
        self.scene_render_rgb: U8 | None = None
        self._rover_seen = False
        self.seat_error_m = float("nan")
        self._rover_twist: tuple[float, float, float] | None = None  # (v, ω, until sim s)
        self._blind_until = -math.inf  # failsafe injection: the drone's camera sees nothing

    def _place_by_hand(self) -> None:
        """Scenario set-up: a person seats the drone near, not exactly at, its nominal seat."""
        dx, dy = self.rng.normal(0.0, self.cfg.seat_sigma_m, 2)
        dyaw = float(self.rng.normal(0.0, self.cfg.seat_sigma_rad))
        T = bodies.T_base_seat() @ geometry.make_T(geometry.rot_z(dyaw), (dx, dy, 0.0))
        self.sim.drone(self.drone_id).seat_on(self.sim.rover.name, T)
        self.sim.step(self.cfg.dt_s)

    # -- the rover's side ------------------------------------------------------------------------
    def rover_camera_estimate(self) -> F64:
        """Where the rover believes its camera is: wheel odometry ∘ the camera's mounting."""
        r = self.sim.rover
        return r.odom_T_world_base @ (geometry.inv_T(r.T_world_base) @ r.T_world_camera)

    def rover_deck_estimate(self) -> tuple[F64, float]:
        T = self.sim.rover.odom_T_world_base @ bodies.T_base_deck()
        return T[:3, 3].copy(), geometry.yaw_of(T)

    def build_map(self) -> None:
        intr = self.sim.rover_intrinsics
        for i in range(self.cfg.map_frames if len(self.mapper.map) == 0 else 0):
            rgb, depth, _ = self.sim.rover_rgbd()
            self.mapper.add(
                Decoded(
                    f"rover-{i}",
                    map_pb2.MapKeyframe.SOURCE_ROVER,
                    rgb,
                    depth,
                    intr,
                    self.rover_camera_estimate(),
                )
            )
            self.sim.step(self.cfg.dt_s)
        rgb, depth, _ = self.sim.rover_rgbd()
        self.detector.learn_background(rgb, depth)

    @property
    def pmap(self) -> PointMap:
        return self.mapper.map

    def _render_at(self, T_world_camera: F64) -> tuple[U8, npt.NDArray[np.float32]] | None:
        """The rover's map seen from a pose (map-anchored VO: the drone borrows the rover's geometry)."""
        if len(self.pmap) == 0:
            return None
        v = render(self.pmap, T_world_camera, self.vo_intr)
        return v.color, v.depth_m

    def _depth_at(self, T_world_camera: F64) -> npt.NDArray[np.float32] | None:
        if len(self.pmap) == 0:
            return None
        return render(self.pmap, T_world_camera, self.vo_intr, want={"depth"}).depth_m

    # -- the drone's side --------------------------------------------------------------------------
    def drone_frame(self) -> U8:
        if self.sim.t_s < self._blind_until:
            return np.zeros((self.vo_intr.height, self.vo_intr.width, 3), np.uint8)
        d = self.sim.drone(self.drone_id)
        rgb, _ = self.sim.world.render(d.T_world_camera, self.vo_intr, exclude=(d.name,))
        return rgb

    def nominal_seat(self) -> F64:
        """Where the drone is expected to be before take-off: its seat on the deck, or its known
        waiting place on the floor."""
        if self.start_T_world_body is not None:
            return self.start_T_world_body
        return self.sim.rover.odom_T_world_base @ bodies.T_base_seat()

    def fly(self, cmd: drone_pb2.DroneCommand, timeout_s: float = 60.0) -> str:
        """Fly one command outside the mission machine (e.g. clearing the deck), tracking meanwhile."""
        self.send(cmd)
        t_end = self.sim.t_s + timeout_s
        step = 0
        while self.sim.t_s < t_end:
            self.sim.step(self.cfg.dt_s)
            step += 1
            self._poll()
            self._track(step)
            if self._outcome is not None:
                out, self._outcome = self._outcome, None
                for _ in range(int(1.0 / self.cfg.dt_s)):  # settle, as the machine does
                    self.sim.step(self.cfg.dt_s)
                    step += 1
                    self._track(step)
                return out
        return "timeout"

    def park(self, x_m: float, y_m: float) -> bool:
        """Clear the deck for the next drone: take off, fly to (x, y) on the floor, land there."""
        mk = drone_pb2.DroneCommand
        if self.fly(mk(drone_id=self.drone_id, kind=Kind.KIND_TAKEOFF)) != "ok":
            return False
        pos = self._position()
        if pos is None:
            return False
        d = np.array([x_m, y_m, 0.8]) - pos
        c, s = math.cos(self._yaw()), math.sin(self._yaw())
        body = (c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2])
        go = mk(drone_id=self.drone_id, kind=Kind.KIND_GO, speed_mps=0.5)
        go.target_m.x, go.target_m.y, go.target_m.z = body
        self.fly(go)
        return self.fly(mk(drone_id=self.drone_id, kind=Kind.KIND_LAND)) == "ok"

    def do_preflight(self) -> PreflightResult:
        image = self.sim.drone_image(self.drone_id)
        # from the floor the drone's camera is 25 cm below the rover's: fewer of its features match the
        # generated scene than on the seat, right behind the rover's camera; 15 still fix a pose
        min_points = 30 if self.start_T_world_body is None else 15
        res = preflight(
            image, self.pmap, self.nominal_seat(), self.T_bc, self.sim.drone_intrinsics, min_points=min_points
        )
        # scoring only: how far the recovered seat is from where the drone really sits
        self.seat_error_m = float(
            np.linalg.norm(res.T_world_body[:3, 3] - self.sim.drone(self.drone_id).T_world_body[:3, 3])
        )
        if res.ok:
            self.tracker.handover(
                self.sim.t_s,
                self.drone_frame(),
                res.T_world_body,
                render(self.pmap, res.T_world_body @ self.T_bc, self.vo_intr).depth_m,
            )
            self.estimate = None
        self._preflight = res
        return res

    def _context(self) -> safety.Context:
        d = self.sim.drone(self.drone_id)
        pos = self._position()
        return safety.Context(
            flying=d.flying,
            battery_pct=self.state().battery_pct,
            state_stale=not self._link_ok,
            position_m=None if pos is None else (float(pos[0]), float(pos[1]), float(pos[2])),
            yaw_rad=self._yaw(),
            pose_age_s=0.0,
        )

    def _position(self) -> F64 | None:
        if self.tracker.filter is None:
            return None
        return np.asarray(self.tracker.filter.position, dtype=np.float64)

    def _yaw(self) -> float:
        return float(self.tracker.filter.yaw) if self.tracker.filter is not None else 0.0

    def send(self, cmd: drone_pb2.DroneCommand) -> None:
        try:
            plan = safety.plan(cmd, self._context(), self.limits)
        except safety.Rejected as exc:
            self._outcome = f"rejected: {exc}"
            return
        t = self.sim.t_s
        if plan.hover_s > 0 or plan.text is None:
            self._hover_until = t + max(plan.hover_s, self.cfg.dt_s)
            return
        reply = self.sim.drone_send(self.drone_id, plan.text)
        if reply is not None:
            self._outcome = reply if reply != "ok" else "ok"
            return
        if not plan.expect_reply:
            self._outcome = "ok"
            return
        self._pending = plan.text
        self._tell_tracker(cmd, t)

    def _tell_tracker(self, cmd: drone_pb2.DroneCommand, t: float) -> None:
        if self.tracker.filter is None:
            return
        if cmd.kind == Kind.KIND_TAKEOFF:
            self.tracker.command(t, (0.0, 0.0, self.sim.config.drone.takeoff_height_m), 0.0, duration_s=4.0)
        elif cmd.kind == Kind.KIND_MOVE:
            unit = safety.DIRECTIONS[cmd.direction][1]
            self.tracker.command(t, np.asarray(unit) * round(cmd.distance_m * 100) / 100.0)
        elif cmd.kind == Kind.KIND_GO:
            self.tracker.command(t, np.round(geometry.from_vec3(cmd.target_m) * 100) / 100.0)
        elif cmd.kind == Kind.KIND_ROTATE:
            self.tracker.command(t, np.zeros(3), math.radians(round(math.degrees(cmd.angle_rad))))

    def _poll(self) -> None:
        if self._pending is not None:
            r = self.sim.drone_reply(self.drone_id)
            if r is not None:
                self._outcome, self._pending = r, None
                if self.tracker.filter is not None:
                    self.tracker.motion_done()
        if self._hover_until is not None and self.sim.t_s >= self._hover_until:
            self._hover_until, self._outcome = None, "ok"

    def capture(self) -> bool:
        """Paper Fig. 14: the drone's image at its fused pose becomes a scene in the map."""
        d = self.sim.drone(self.drone_id)
        intr = self.sim.drone_intrinsics
        rgb, _ = self.sim.world.render(d.T_world_camera, intr, exclude=(d.name,))
        T_wc = self.tracker.predicted_T_world_body() @ self.T_bc
        self.scene_rgb = rgb
        try:
            self.mapper.add(
                Decoded(f"drone-scene-{self.sim.t_s:.1f}", map_pb2.MapKeyframe.SOURCE_DRONE, rgb, None, intr, T_wc)
            )
        except ValueError:
            return False
        self.scene_render_rgb = render(self.pmap, T_wc, intr).color
        return True

    # -- the loop ----------------------------------------------------------------------------------
    def state(self) -> tello_text.StateSample:
        """The drone's telemetry as drone_link reads it: the Tello state string in SI units."""
        return tello_text.parse_state(self.sim.drone_state_string(self.drone_id).encode("ascii"))

    def observe(self) -> Observation:
        d = self.sim.drone(self.drone_id)
        st = self.state()
        f = self.tracker.filter
        deck, deck_yaw = self.rover_deck_estimate()
        pos = self._position()
        sigma = math.sqrt(float(np.max(np.diag(f.position_cov)))) if f is not None else math.inf
        outcome, self._outcome = self._outcome, None
        busy = self._pending is not None or self._hover_until is not None
        return Observation(
            t_s=self.sim.t_s,
            flying=d.flying,
            tof_m=st.tof_m,
            battery_pct=st.battery_pct,
            link_ok=self._link_ok,
            position_m=pos,
            yaw_rad=self._yaw(),
            sigma_m=sigma,
            tracking_lost=bool(f.lost) if f is not None else False,
            deck_m=deck,
            deck_yaw_rad=deck_yaw,
            command_busy=busy,
            last_outcome=outcome,
            rover_sees_drone=self._rover_seen,
            map_points=len(self.pmap),
            preflight_ok=None if self._preflight is None else self._preflight.ok,
            preflight_reason="" if self._preflight is None else self._preflight.reason,
            scene_sent=self._scene_sent,
            rover_moving=self._rover_twist is not None,
        )

    def _apply(self, actions: list[Action]) -> None:
        for a in actions:
            if a.kind == "preflight":
                self.do_preflight()
            elif a.kind == "capture":
                self._scene_sent = self.capture()
            elif a.kind == "rover" and a.rover_twist is not None:
                v, w, duration = a.rover_twist
                self._rover_twist = (v, w, self.sim.t_s + duration)
            elif a.kind == "drone" and a.command is not None:
                if a.command.kind == Kind.KIND_EMERGENCY:
                    self.sim.drone_send(self.drone_id, "emergency")
                    self._pending = self._hover_until = None
                else:
                    self.send(a.command)

    def _inject(self, t: float) -> None:
        for when, what in self.cfg.inject:
            if abs(t - when) < self.cfg.dt_s / 2:
                if what == "link_silent":
                    self._link_ok = False
                elif what == "lose_tracking" and self.tracker.filter is not None:
                    # the camera is blinded for 2 s (a hand over the lens, a dark doorway): nothing to
                    # track, and the estimate's uncertainty blown up as after a long blind stretch
                    self._blind_until = t + 2.0
                    self.tracker.filter.kf.P[:3, :3] = np.eye(3) * 4.0
                elif what == "battery_low":
                    self.sim.drone(self.drone_id).battery_pct = 20.0
                elif what.startswith("operator_"):
                    kind = {
                        "operator_hover": MC.KIND_ABORT_HOVER,
                        "operator_land": MC.KIND_ABORT_LAND,
                        "operator_emergency": MC.KIND_EMERGENCY,
                    }[what]
                    self.machine.request(kind)

    def _track(self, step: int) -> None:
        if self.tracker.filter is None:
            return
        d = self.sim.drone(self.drone_id)
        st = self.state()
        self.tracker.set_attitude(st.roll_rad, st.pitch_rad)
        est = self.tracker.on_drone_frame(self.sim.t_s, self.drone_frame())
        if step % self.cfg.rover_every == 0:
            rgb, depth, _ = self.sim.rover_rgbd()
            det = self.detector.detect(rgb, depth, self.rover_camera_estimate())
            self._rover_seen = det is not None
            if det is not None:
                est = self.tracker.on_rover_detection(self.sim.t_s, det.position_world_m, det.depth_m)
        self.estimate = est
        self.samples.append(
            Sample(
                self.sim.t_s,
                self.machine.state.value,
                np.array(est.position_m, float),
                d.T_world_body[:3, 3].copy(),
                est.rover_used,
                est.vo_used,
            )
        )

    def _drive_rover(self) -> None:
        """The rover's base carries out the drive (the UGV's speed command, renewed every step)."""
        if self._rover_twist is None:
            return
        v, w, until = self._rover_twist
        if self.sim.t_s < until:
            self.sim.rover.set_twist(v, w)
            return
        self.sim.rover.set_twist(0.0, 0.0)
        if abs(self.sim.rover.velocity_mps) < 1e-3 and abs(self.sim.rover.yaw_rate_radps) < 1e-3:
            self._rover_twist = None

    def run(self, on_step: Callable[[LockstepMission], None] | None = None) -> RunResult:
        wall0 = time.perf_counter()
        self.build_map()
        ok, why = self.machine.request(MC.KIND_START, self.observe())
        if not ok:
            return self._result(wall0, refused=why)
        step = 0
        while (
            self.machine.state not in (State.LANDED, State.FAILED, State.ABORTED) and self.sim.t_s < self.cfg.max_sim_s
        ):
            self._apply(self.machine.step(self.observe()))
            self._drive_rover()
            self.sim.step(self.cfg.dt_s)
            step += 1
            self._inject(self.sim.t_s)
            self._poll()
            self._track(step)
            if on_step is not None:
                on_step(self)
            if self.machine.state == State.HOVERING and self.sim.t_s > self.cfg.max_sim_s - 1:
                break
        # let the drone come to rest before scoring
        for _ in range(int(1.0 / self.cfg.dt_s)):
            self.sim.step(self.cfg.dt_s)
        return self._result(wall0)

    def _result(self, wall0: float, refused: str = "") -> RunResult:
        d = self.sim.drone(self.drone_id)
        landed = self.machine.state == State.LANDED and not d.flying
        err, guard, missed, off = landing_score(self.sim, self.drone_id) if landed else (math.nan, False, True, (0, 0))
        states: list[dict[str, object]] = [
            {"t_s": round(t.t_s, 2), "from": t.from_state.value, "to": t.to_state.value, "reason": t.reason}
            for t in self.machine.history
        ]
        return RunResult(
            self.cfg.seed,
            landed and not missed,
            err,
            guard,
            missed,
            off,
            states,
            self.sim.t_s,
            time.perf_counter() - wall0,
            self._preflight,
            self.samples,
            self.scene_rgb,
            self.scene_render_rgb,
            refused,
            self.seat_error_m,
        )


def run_mission(cfg: RunConfig) -> RunResult:
    return LockstepMission(cfg).run()


# Where the second drone waits (someone put it on the floor beside the rover, facing the same way).
WAIT_SPOT = (0.25, 0.75, 0.0)
PARK_SPOT = (-0.7, 0.8)


def run_two_drones(seed: int, profile: str = "short", dt_s: float = 1.0 / 15.0) -> dict[str, object]:
    """The paper's future work: two drones take turns on one rover (lock-step, seeded).

    Drone 0 flies its mission from the deck and lands on it, then clears the deck (parks on the
    floor). Drone 1, waiting on the floor beside the rover, takes off, flies to the deck and lands
    on it, then flies its own mission from the deck and lands back on it. Both take off from and
    land back on the same rover, one after the other; each landing is scored from the truth.
    """
    sim = Simulation(SimConfig(seed=seed, drones=2))
    rng = np.random.default_rng([seed, 77])
    wx, wy, wyaw = WAIT_SPOT
    T_wait_nominal = geometry.body_pose(wx, wy, bodies.DRONE_HALF_H_M, wyaw)
    dx, dy = rng.normal(0.0, 0.015, 2)
    sim.drone("1").place(wx + dx, wy + dy, 0.0, wyaw + float(rng.normal(0.0, math.radians(2.0))))
    cfg = RunConfig(seed=seed, profile=profile, dt_s=dt_s)
    m0 = LockstepMission(cfg, sim, "0")
    m0._place_by_hand()
    r0 = m0.run()
    parked = bool(r0.landed) and m0.park(*PARK_SPOT)
    to_deck = RunConfig(seed=seed, profile="none", dt_s=dt_s, mission=mission_config("none", start_on_deck=False))
    r1a = (
        LockstepMission(to_deck, sim, "1", mapper=m0.mapper, start_T_world_body=T_wait_nominal).run()
        if parked
        else None
    )
    r1b = LockstepMission(cfg, sim, "1", mapper=m0.mapper).run() if r1a is not None and r1a.landed else None

    def summary(r: RunResult | None) -> dict[str, object] | None:
        if r is None:
            return None
        return {
            "landed": bool(r.landed),
            "landing_error_m": None if math.isnan(r.landing_error_m) else r.landing_error_m,
            "on_guard": bool(r.on_guard),
            "final_state": r.states[-1]["to"] if r.states else "IDLE",
            "refused": r.refused,
            "sim_s": r.duration_s,
        }

    errs = [r.landing_error_m for r in (r0, r1b) if r is not None and r.landed]
    return {
        "seed": seed,
        "drone0": summary(r0),
        "drone0_parked": parked,
        "drone1_to_deck": summary(r1a),
        "drone1": summary(r1b),
        "errors_m": errs,
        "both_within_15cm": len(errs) == 2 and all(e <= 0.15 for e in errs),
    }


def seat_truth(sim: Simulation, drone_id: str = "0") -> F64:
    return sim.drone(drone_id).T_world_body
