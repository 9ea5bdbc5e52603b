"""resight eval landing --live: the landing experiment (IV.C) on the real multi-process stack.

The stack is started exactly as ``make run`` starts it (``resight up --profile sim``: a router and one
OS process per service) in a scratch run/data folder, with ``RESIGHT_MISSION_PROFILE`` as the lock-step
default (``short``). Once every service of the profile holds its liveliness token, each run ``i``:

1. resets the world over the bus to seed ``S + i`` (``SimControl RESET``: the lock-step world of that
   seed, drone 0 seated by hand with the seed's placement error);
2. resets rover_sensing (the rover is back at the origin), the map store (empty), and rover_sensing
   once more, so the first keyframe of the new world goes into the emptied map and nothing of the old
   world follows it;
3. waits until the map store holds the new keyframes (``MapStats`` points > 0 at or after the reset's
   version), the drone's state is fresh (on the deck) and its video shows the new world;
4. sends ``MissionCommand START``, follows ``mission/status`` to a terminal state (LANDED, FAILED,
   ABORTED; a run that times out is told to land now);
5. lets the drone settle (1.5 s) and scores its resting position against the deck from the simulator's
   truth (:func:`resight.vehicles.deck_landing`: a guard counts 0.15 m, off the deck is a failure).

``back_to_back``: one world, one map, no reset between missions: the world is reset once (step 1-3 for seed
``S``), then each mission starts from where the last one left the drone (step 3 waits only for a fresh state
and video of the drone at rest, step 4 and 5 as above); a row then also says where the drone sat before its
start (``start_in_deck_m``, the deck frame, truth) and how many 3-D points its pre-flight handed over.

Output: the lock-step evaluation's keys (``runs, errors_m, mean_m, std_m, max_m, success_rate, ...``)
plus ``durations_s`` (wall time of each mission, START accepted → terminal state), ``mode: "live"`` and
``per_run`` rows. The stack is stopped at the end (SIGINT to the launcher, as Ctrl-C does).
The stack listens on its fixed ports (router 7447, Tello 8889/8890/11111, dashboard 8765): run it where
no other stack runs (the tests use a private network namespace).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from google.protobuf.message import Message
from resight import geometry, vehicles
from resight.bus import keys
from resight.bus.channels import RingChannel
from resight.bus.node import Node, R, RequestError
from resight.launcher.profiles import profile_services
from resight.launcher.status import collect
from resight.settings import BusSettings
from resight.v1 import common_pb2, drone_pb2, map_pb2, mission_pb2, rover_pb2, sim_pb2, tracker_pb2
from tqdm import tqdm

log = logging.getLogger(__name__)

TERMINAL = frozenset({"LANDED", "FAILED", "ABORTED"})


class LiveError(RuntimeError):
    """The stack or a run could not go on; the message says what was waited for."""


def blank_row(seed: int, final_state: str = "IDLE", **fields: Any) -> dict[str, Any]:
    """A run's row before (or without) its flight: not landed, missed."""
    return {
        "seed": seed,
        "landed": False,
        "landing_error_m": None,
        "on_guard": False,
        "missed": True,
        "offset_m": None,
        "final_state": final_state,
        "states": [],
        "duration_s": 0.0,
        "timed_out": False,  # not over within mission_timeout_s: told to land now
        "mission_id": "",
        "refused": "",
        **fields,
    }


@dataclass(frozen=True)
class LiveConfig:
    runs: int = 10
    seed: int = 0
    profile: str = "short"  # RESIGHT_MISSION_PROFILE of the stack
    drone_id: str = "0"
    rover_id: str = "0"
    mission_timeout_s: float = 300.0  # START accepted → terminal state
    startup_timeout_s: float = 240.0  # `resight up` → every service alive
    ready_timeout_s: float = 90.0  # reset → map and drone ready, START accepted
    settle_s: float = 1.5  # the drone comes to rest before it is scored
    drain_s: float = 0.5  # camera frames of the old world leave the pipeline before rover_sensing resets
    video_settle_s: float = 1.5  # drone video of the new world only: frames this long after the reset
    workdir: Path | None = None  # run/data folders and the stack's log; None = a temporary folder
    back_to_back: bool = False  # one world and map for every mission, the drone where it landed (no reset)


@dataclass
class _Seen:
    """The latest of each stream the evaluation follows (filled on the node's worker threads)."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    truth: dict[str, sim_pb2.TruthPose] = field(default_factory=dict)
    drone_state: drone_pb2.DroneState | None = None
    drone_state_t: float = -math.inf
    video_t: float = -math.inf  # when the latest drone video frame arrived (monotonic s)
    stats: map_pb2.MapStats | None = None
    status: dict[str, mission_pb2.MissionStatus] = field(default_factory=dict)  # by mission id
    handover_points: dict[str, int] = field(default_factory=dict)  # pre-flight's 3-D points, by hand-over id
    changed: threading.Condition = field(init=False)

    def __post_init__(self) -> None:
        self.changed = threading.Condition(self.lock)

    def wait_for(self, pred: Callable[[], bool], timeout_s: float) -> bool:
        with self.changed:
            return self.changed.wait_for(pred, timeout_s)


# --- the stack ------------------------------------------------------------------------------
class Stack:
    """``resight up --profile sim`` as a child process, its output in ``log_path``."""

    def __init__(self, workdir: Path, env: dict[str, str]) -> None:
        self.workdir = workdir
        self.log_path = workdir / "stack.log"
        self.env = env
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        argv = [sys.executable, "-m", "resight.cli", "up", "--profile", "sim"]
        with open(self.log_path, "ab") as out:
            # its own session: a Ctrl-C in our terminal reaches us, and we stop the stack ourselves
            self.proc = subprocess.Popen(
                argv,
                env=self.env,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        log.info("stack started (launcher pid %d), log %s", self.proc.pid, self.log_path)

    def check(self) -> None:
        if self.proc is not None and self.proc.poll() is not None:
            raise LiveError(f"the stack's launcher exited with code {self.proc.returncode}:\n{self.tail()}")

    def router_endpoint(self) -> str | None:
        """The endpoint of the launcher's ``router: ...`` line, None before it is printed."""
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return None
        for line in text.splitlines():
            if line.startswith("router: "):
                return line.removeprefix("router: ").strip()
        return None

    def tail(self, lines: int = 40) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return "(no stack log)"

    def stop(self, timeout_s: float = 30.0) -> int | None:
        """SIGINT to the launcher (it stops every service), then SIGTERM, then SIGKILL."""
        p = self.proc
        if p is None or p.poll() is not None:
            return None if p is None else p.returncode
        for sig, wait_s in ((signal.SIGINT, timeout_s), (signal.SIGTERM, 10.0), (signal.SIGKILL, 10.0)):
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(sig)
            try:
                return p.wait(wait_s)
            except subprocess.TimeoutExpired:
                log.warning("the stack did not stop within %.0f s of %s", wait_s, signal.Signals(sig).name)
        return None


def stack_env(cfg: LiveConfig, workdir: Path) -> dict[str, str]:
    env = dict(os.environ)
    env.update(
        {
            "RESIGHT_RUN_DIR": str(workdir / "run"),
            "RESIGHT_DATA_DIR": str(workdir / "data"),
            "RESIGHT_MISSION_PROFILE": cfg.profile,
            # the first world is already the first run's (each run resets it anyway)
            "RESIGHT_SIM_SEED": str(cfg.seed),
            "RESIGHT_SIM_SEAT_BY_HAND": "true",
            "PYTHONUNBUFFERED": "1",
        }
    )
    return env


def open_node(stack: Stack, timeout_s: float) -> Node:
    """A client session on the stack's router, once the launcher says where its router listens (the
    ``router: <endpoint>`` line it prints when the router is open)."""
    deadline = time.monotonic() + timeout_s
    while True:
        stack.check()
        endpoint = stack.router_endpoint()
        problem = "it printed no router line"
        if endpoint is not None:
            try:
                return Node(BusSettings(connect=[endpoint], connect_timeout_s=2.0))
            except zenoh.ZError as exc:  # not accepting yet: try again
                problem = f"{endpoint}: {exc}"
        if time.monotonic() > deadline:
            raise LiveError(f"no session on the stack's router within {timeout_s:.0f} s ({problem})\n{stack.tail()}")
        time.sleep(0.2)


def wait_alive(node: Node, stack: Stack, services: list[str], timeout_s: float) -> float:
    """Block until every service holds its liveliness token; returns how long it took."""
    t0 = time.monotonic()
    missing = set(services)
    while missing:
        stack.check()
        alive = {s.service for s in collect(node, wait_s=0.5).services if s.alive}
        missing = set(services) - alive
        if missing and time.monotonic() - t0 > timeout_s:
            raise LiveError(
                f"services not alive within {timeout_s:.0f} s: {', '.join(sorted(missing))}\n{stack.tail()}"
            )
        if missing:
            time.sleep(0.5)
    return time.monotonic() - t0


# --- one run --------------------------------------------------------------------------------
class LiveRunner:
    """Drives runs on a live stack through one client session."""

    def __init__(self, node: Node, cfg: LiveConfig, stack: Stack) -> None:
        self.node, self.cfg, self.stack = node, cfg, stack
        self.seen = _Seen()
        prefix = node.settings.key_prefix
        d, r = cfg.drone_id, cfg.rover_id

        def on_truth(m: sim_pb2.TruthPose, key: str) -> None:
            kind, vid = keys.parse_truth(key, prefix)
            with self.seen.changed:
                self.seen.truth[f"{kind}/{vid}"] = m
                self.seen.changed.notify_all()

        def on_state(m: drone_pb2.DroneState, _k: str) -> None:
            with self.seen.changed:
                self.seen.drone_state, self.seen.drone_state_t = m, time.monotonic()
                self.seen.changed.notify_all()

        def on_video(_m: drone_pb2.DroneVideoFrame, _k: str) -> None:
            with self.seen.changed:
                self.seen.video_t = time.monotonic()
                self.seen.changed.notify_all()

        def on_stats(m: map_pb2.MapStats, _k: str) -> None:
            with self.seen.changed:
                self.seen.stats = m
                self.seen.changed.notify_all()

        def on_status(m: mission_pb2.MissionStatus, _k: str) -> None:
            with self.seen.changed:
                if m.mission_id:
                    self.seen.status[m.mission_id] = m
                self.seen.changed.notify_all()

        def on_handover(m: tracker_pb2.Handover, _k: str) -> None:
            with self.seen.changed:
                self.seen.handover_points[m.handover_id] = int(m.matched_points)
                self.seen.changed.notify_all()

        node.subscribe(keys.drone_handover(d), tracker_pb2.Handover, on_handover)
        node.subscribe(keys.SIM_TRUTH_ALL, sim_pb2.TruthPose, on_truth, channel=RingChannel(64))
        node.subscribe(keys.drone_state(d), drone_pb2.DroneState, on_state)
        node.subscribe(keys.drone_video(d), drone_pb2.DroneVideoFrame, on_video)
        node.subscribe(keys.MAP_STATS, map_pb2.MapStats, on_stats, channel=RingChannel(16))
        node.subscribe(keys.MISSION_STATUS, mission_pb2.MissionStatus, on_status, channel=RingChannel(64))
        self._rover = r

    def _ask(self, key: str, msg: Message, reply: type[R], what: str, timeout_s: float = 30.0) -> R:
        try:
            return self.node.request(key, msg, reply, timeout_s=timeout_s)
        except RequestError as exc:
            raise LiveError(f"{what}: {exc}\n{self.stack.tail()}") from None

    @staticmethod
    def _header() -> common_pb2.Header:
        return common_pb2.Header(stamp_ns=time.time_ns())

    def reset(self, seed: int) -> None:
        """World, rover and map back to the start of a run of ``seed`` (see the module's docstring)."""
        c = self.cfg
        ack = self._ask(
            keys.sim_control(),
            sim_pb2.SimControl(
                header=self._header(), request_id=uuid.uuid4().hex, kind=sim_pb2.SimControl.KIND_RESET, seed=seed
            ),
            sim_pb2.SimControlAck,
            "sim reset",
        )
        if not ack.accepted:
            raise LiveError(f"the simulator refused the reset to seed {seed}: {ack.error}")
        reset_stamp, reset_t = ack.header.stamp_ns, time.monotonic()
        time.sleep(c.drain_s)
        self._reset_rover()
        m = self._ask(
            keys.MAP_RESET,
            map_pb2.MapReset(
                header=self._header(), request_id=uuid.uuid4().hex, reason=f"eval landing --live, seed {seed}"
            ),
            map_pb2.MapResetAck,
            "map reset",
        )
        if not m.done:
            raise LiveError(f"the map store did not reset: {m.error}")
        self._reset_rover()
        version = m.map_version

        def ready() -> bool:
            s, st = self.seen.stats, self.seen.drone_state
            truth = self.seen.truth.get(f"drone/{c.drone_id}")
            return bool(
                s is not None
                and s.map_version >= version
                and s.points > 0
                and st is not None
                and time.monotonic() - self.seen.drone_state_t < 1.0
                and not st.stale
                and not st.flying
                and truth is not None
                and truth.header.stamp_ns >= reset_stamp
                and self.seen.video_t > reset_t + c.video_settle_s
                and time.monotonic() - self.seen.video_t < 1.0
            )

        if not self.seen.wait_for(ready, c.ready_timeout_s):
            s, st = self.seen.stats, self.seen.drone_state
            video = "none" if math.isinf(self.seen.video_t) else f"{time.monotonic() - self.seen.video_t:.1f} s old"
            raise LiveError(
                f"seed {seed}: not ready within {c.ready_timeout_s:.0f} s after the reset "
                f"(map: {s.points if s else 'no stats'} points at version {s.map_version if s else '-'} "
                f"≥ {version}?; drone state: {'none' if st is None else f'stale={st.stale} flying={st.flying}'}; "
                f"drone video: {video})"
            )

    def wait_at_rest(self) -> None:
        """Back to back: the drone's state fresh and on the ground, its video coming, the map not empty
        (nothing is reset: the drone is where the last mission left it)."""
        c = self.cfg
        t0 = time.monotonic()

        def ready() -> bool:
            s, st, now = self.seen.stats, self.seen.drone_state, time.monotonic()
            return bool(
                s is not None
                and s.points > 0
                and st is not None
                and now - self.seen.drone_state_t < 1.0
                and not st.stale
                and not st.flying
                and self.seen.video_t > t0
                and now - self.seen.video_t < 1.0
            )

        if not self.seen.wait_for(ready, c.ready_timeout_s):
            st = self.seen.drone_state
            raise LiveError(
                f"drone not at rest with fresh state and video within {c.ready_timeout_s:.0f} s "
                f"(state: {'none' if st is None else f'stale={st.stale} flying={st.flying}'})"
            )

    def start_in_deck(self) -> list[float] | None:
        """Where the drone sits now, the deck frame (x forward, y left, m; truth)."""
        with self.seen.lock:
            rover = self.seen.truth.get(f"rover/{self._rover}")
            drone = self.seen.truth.get(f"drone/{self.cfg.drone_id}")
        if rover is None or drone is None:
            return None
        T_deck = geometry.pose_to_T(rover.T_world_body) @ vehicles.T_base_deck()
        p = geometry.inv_T(T_deck) @ np.append(geometry.from_vec3(drone.T_world_body.position_m), 1.0)
        return [float(p[0]), float(p[1])]

    def _reset_rover(self) -> None:
        ack = self._ask(
            keys.rover_reset(self._rover),
            rover_pb2.RoverReset(
                header=self._header(),
                request_id=uuid.uuid4().hex,
                rover_id=self._rover,
                T_world_base=geometry.T_to_pose(np.eye(4)),  # the world's origin is the rover's start
            ),
            rover_pb2.RoverResetAck,
            "rover reset",
        )
        if not ack.accepted:
            raise LiveError(f"rover_sensing refused the reset: {ack.error}")

    def start_mission(self) -> tuple[str, str]:
        """(mission id, "") once START is accepted; ("", last refusal) when it never is. A refusal is
        retried until ``ready_timeout_s`` (the mission service hears of the new map a moment later)."""
        deadline = time.monotonic() + self.cfg.ready_timeout_s
        why = ""
        while time.monotonic() < deadline:
            ack = self._ask(
                keys.MISSION_CMD,
                mission_pb2.MissionCommand(
                    header=self._header(),
                    request_id=uuid.uuid4().hex,
                    kind=mission_pb2.MissionCommand.KIND_START,
                    drone_ids=[self.cfg.drone_id],
                    rover_id=self._rover,
                    operator="eval-landing-live",
                ),
                mission_pb2.MissionCommandAck,
                "mission start",
                timeout_s=10.0,
            )
            if ack.accepted:
                return ack.mission_id, ""
            why = ack.error
            time.sleep(0.5)
        return "", why

    def follow(self, mission_id: str) -> mission_pb2.MissionStatus | None:
        """The mission's status once terminal; on a timeout it is told to land now (and given 60 s)."""

        def terminal() -> bool:
            m = self.seen.status.get(mission_id)
            return m is not None and m.state in TERMINAL

        if self.seen.wait_for(terminal, self.cfg.mission_timeout_s):
            return self.seen.status[mission_id]
        log.warning("mission %s not over within %.0f s: landing it now", mission_id, self.cfg.mission_timeout_s)
        with contextlib.suppress(LiveError):
            self._ask(
                keys.MISSION_CMD,
                mission_pb2.MissionCommand(
                    header=self._header(),
                    request_id=uuid.uuid4().hex,
                    kind=mission_pb2.MissionCommand.KIND_LAND_NOW,
                    operator="eval-landing-live",
                ),
                mission_pb2.MissionCommandAck,
                "mission land now",
            )
        self.seen.wait_for(terminal, 60.0)
        return None

    def score(self) -> vehicles.DeckLanding | None:
        with self.seen.lock:
            rover = self.seen.truth.get(f"rover/{self._rover}")
            drone = self.seen.truth.get(f"drone/{self.cfg.drone_id}")
        if rover is None or drone is None:
            return None
        T_deck = geometry.pose_to_T(rover.T_world_body) @ vehicles.T_base_deck()
        return vehicles.deck_landing(T_deck, geometry.from_vec3(drone.T_world_body.position_m))

    def one_run(self, seed: int, reset: bool = True) -> dict[str, Any]:
        """One mission: from a world reset to ``seed`` or (``reset`` False) from where the drone is."""
        t_run = time.monotonic()
        if reset:
            self.reset(seed)
        else:
            self.wait_at_rest()
        start_in_deck = self.start_in_deck()
        mission_id, refused = self.start_mission()
        row = blank_row(seed, mission_id=mission_id, refused=refused, start_in_deck_m=start_in_deck)
        if not mission_id:
            row["run_wall_s"] = time.monotonic() - t_run
            return row
        t0 = time.monotonic()
        end = self.follow(mission_id)
        row["duration_s"] = time.monotonic() - t0
        last = self.seen.status.get(mission_id)
        if last is not None:
            row["final_state"] = last.state
            row["states"] = [{"from": t.from_state, "to": t.to_state, "reason": t.reason} for t in last.history]
        row["timed_out"] = end is None
        row["preflight_points"] = next(
            (n for h, n in self.seen.handover_points.items() if f"-{mission_id}-" in h), None
        )
        row["preflight"] = next((s["reason"] for s in row["states"] if s["from"] == "PREFLIGHT"), "")
        time.sleep(self.cfg.settle_s)  # the drone settles; truth keeps coming
        s = self.score()
        if s is not None:
            row.update(landing_error_m=s.error_m, on_guard=s.on_guard, missed=not s.on_deck, offset_m=list(s.offset_m))
        # landed = the mission ended by itself, says so, and the drone rests on the rover's deck
        row["landed"] = bool(end is not None and end.state == "LANDED" and s is not None and s.on_deck)
        row["run_wall_s"] = time.monotonic() - t_run
        return row


# recorded by ``--record``: enough to follow the estimate against the truth and the mission's decisions
RECORDED = (
    keys.SIM_TRUTH_ALL,
    *(keys.vehicle_any("drone", t) for t in ("pose", "state", "cmd", "ack")),
    *(keys.vehicle_any("rover", t) for t in ("pose", "odom", "detection")),
    keys.MISSION_STATUS,
)


@contextlib.contextmanager
def recording(path: Path | None, env: dict[str, str]) -> Iterator[None]:
    """``resight record`` of :data:`RECORDED` into ``path`` (an MCAP file) while the block runs, on the
    bus that ``env`` names; nothing when ``path`` is None."""
    if path is None:
        yield
        return
    argv = [sys.executable, "-m", "resight.cli", "record", "-o", str(path), "--no-foxglove", *RECORDED]
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        yield
    finally:
        proc.send_signal(signal.SIGINT)  # the recorder closes its file on SIGINT
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@contextlib.contextmanager
def _workdir(path: Path | None) -> Iterator[Path]:
    if path is not None:
        path.mkdir(parents=True, exist_ok=True)
        yield path
        return
    with tempfile.TemporaryDirectory(prefix="resight-live-") as tmp:
        yield Path(tmp)


def run_live(cfg: LiveConfig) -> dict[str, Any]:
    """Start the stack, fly ``cfg.runs`` seeded missions, stop the stack; the evaluation's JSON."""
    from resight_evals.landing import summarise

    if cfg.runs < 1:
        raise ValueError(f"--runs must be >= 1, got {cfg.runs}")
    if cfg.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {cfg.seed}")
    services = [s.name for s in profile_services("sim") if s.available()]
    rows: list[dict[str, Any]] = []
    t_start = time.monotonic()
    with _workdir(cfg.workdir) as work:
        stack = Stack(work, stack_env(cfg, work))
        bar = tqdm(total=cfg.runs, desc="landing (live)", unit="run", file=sys.stderr)
        node: Node | None = None
        try:
            stack.start()
            bar.set_postfix_str("starting the stack")
            node = open_node(stack, cfg.startup_timeout_s)
            startup_s = wait_alive(node, stack, services, cfg.startup_timeout_s)
            runner = LiveRunner(node, cfg, stack)
            for i in range(cfg.runs):
                seed = cfg.seed if cfg.back_to_back else cfg.seed + i
                bar.set_postfix_str(f"mission {i + 1}" if cfg.back_to_back else f"seed {seed}")
                try:
                    rows.append(runner.one_run(seed, reset=not cfg.back_to_back or i == 0))
                except LiveError as exc:  # this run could not be flown; the next world may be
                    stack.check()  # ... unless the stack itself is gone
                    log.warning("seed %d: %s", seed, exc)
                    rows.append(blank_row(seed, "NOT_RUN", error=str(exc)))
                bar.update(1)
        finally:
            bar.close()
            if node is not None:
                node.close()
            rc = stack.stop()
            log.info("stack stopped (launcher exit code %s)", rc)
    out = summarise(rows)
    out.update(
        mode="live",
        back_to_back=cfg.back_to_back,
        preflight_points=[r.get("preflight_points") for r in rows],
        profile=cfg.profile,
        durations_s=[r["duration_s"] for r in rows],
        startup_s=startup_s,
        wall_s=time.monotonic() - t_start,
        services=services,
        stack_exit_code=rc,
    )
    return out
