"""resight eval chaos: ``kill -9`` each service in turn during a live mission; every mission must still land.

The stack is the one ``make run`` starts (``resight up --profile sim``, see :mod:`resight_evals.landing_live`
for the scratch folders and the world reset), run in private namespaces of its own (its fixed ports and
addresses exist only there). For each service in turn, one mission (seed ``S + i``):

1. the world, rover and map are reset and the mission is started, as ``eval landing --live`` does;
2. once the mission flies (a flying state in ``mission/status``) and ``--kill-after`` seconds have passed
   since the start, the service's process (its pid from its own heartbeat) gets SIGKILL;
3. the launcher starts it again: ``back_s`` is the time from the kill until the service's liveliness token
   is there again under a new pid;
4. the mission is followed to its end (a restarted mission service resumes it under the same id) and the
   landing scored against the simulator's truth.

Per run: ``landed`` (the mission says LANDED and the drone rests on the deck), ``landing_error_m``,
``back_s``, ``max_pose_gap_s`` (the longest stretch without a tracked pose while the drone flew),
``keyframes_before``/``keyframes_after`` (the map store's count at the kill and at the end: an
acknowledged keyframe is never lost, so the second is never below the first), ``other_exits`` (services
that exited without being killed: crashes), ``tracebacks`` (threads that died of an exception: crashes
too), ``mission_kept`` (the mission went on under the id it
started with). The JSON: ``{"runs": [...], "landed", "all_landed", "max_back_s", "crashes",
"keyframes_lost", "max_pose_gap_s", "blind_flights", ...}``; a blind flight is one with a pose gap longer
than the mission's re-acquire time (8 s), after which it would have landed in place.

The router is killed like a service (``router``): it is a process of the launcher's, replaced by its
standby, and every service finds the new one by itself (a client retries every 0.1 s).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import zenoh
from resight.bus import keys
from resight.bus.channels import RingChannel
from resight.bus.node import Node
from resight.launcher.cli_up import SetupError, spares_setting
from resight.launcher.profiles import profile_services
from resight.launcher.status import collect, wait_spares
from resight.launcher.supervisor import ROUTER
from resight.v1 import drone_pb2, rover_pb2, tracker_pb2
from resight_mission.machine import FLYING_STATES, MissionConfig
from tqdm import tqdm

from resight_evals.landing_live import (
    LiveConfig,
    LiveError,
    LiveRunner,
    Stack,
    _workdir,
    blank_row,
    open_node,
    recording,
    stack_env,
    wait_alive,
)
from resight_evals.two_hosts import PRIVATE_ENV, private_argv, private_namespaces_available

log = logging.getLogger(__name__)

# the simulator is the world, not a service of the deployment: it is not killed
DEFAULT_SERVICES = (
    "tracker", "mission", "drone_link", "rover_sensing", "map_store", "renderer", "dashboard", "foxglove_bridge",
    ROUTER,
)  # fmt: skip
FLYING = frozenset(s.value for s in FLYING_STATES)
# the mission's re-acquire time: a longer pose gap in flight is a blind flight
REACQUIRE_S = MissionConfig().reacquire_timeout_s


@dataclass(frozen=True)
class ChaosConfig:
    services: tuple[str, ...] = DEFAULT_SERVICES
    kill_after_s: float = 12.0  # after START accepted, and once the drone flies
    live: LiveConfig = field(default_factory=lambda: LiveConfig(runs=1, mission_timeout_s=240.0))
    record: Path | None = None  # an MCAP of the truth, the estimate and the mission's decisions, all runs


@dataclass
class _Flight:
    """Tracked poses and the drone's flying flag as they arrive (node threads)."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    flying: bool = False
    last_pose_t: float | None = None
    max_gap_s: float = 0.0
    recording: bool = False
    last_t: dict[str, float] = field(default_factory=dict)
    max_stream_gap_s: dict[str, float] = field(default_factory=dict)

    def on_state(self, m: drone_pb2.DroneState, _k: str) -> None:
        if m.stale:
            return
        with self.lock:
            self.flying = bool(m.flying)
            if not self.flying:
                self.last_pose_t = None

    def on_pose(self, _m: tracker_pb2.TrackedPose, _k: str) -> None:
        now = time.monotonic()
        with self.lock:
            if self.recording and self.flying and self.last_pose_t is not None:
                self.max_gap_s = max(self.max_gap_s, now - self.last_pose_t)
            self.last_pose_t = now if self.flying else None

    def gap_now(self) -> float:
        """The gap so far (a pose that has not come yet counts too)."""
        with self.lock:
            t = self.last_pose_t
            if self.recording and self.flying and t is not None:
                self.max_gap_s = max(self.max_gap_s, time.monotonic() - t)
            return self.max_gap_s

    def start(self) -> None:
        with self.lock:
            self.recording, self.max_gap_s, self.last_pose_t = True, 0.0, None
            self.last_t.clear()
            self.max_stream_gap_s.clear()

    def on_any(self, name: str) -> Callable[[object, str], None]:
        """The longest gap of one stream while recording (drone video, state: where a pose gap came from)."""

        def handler(_m: object, _k: str) -> None:
            now = time.monotonic()
            with self.lock:
                t = self.last_t.get(name)
                if self.recording and t is not None:
                    self.max_stream_gap_s[name] = max(self.max_stream_gap_s.get(name, 0.0), now - t)
                self.last_t[name] = now

        return handler


def _pid(node: Node, service: str, tries: int = 3) -> int | None:
    """The service's pid from its own heartbeat (1 Hz: each try listens a little longer than a period)."""
    for _ in range(tries):
        for s in collect(node, wait_s=1.2).services:
            if s.service == service and s.alive and s.health is not None and s.health.pid:
                return int(s.health.pid)
    return None


def _exits(log_text: str, killed: str) -> list[str]:
    """Services the launcher saw exit, other than the one killed ("<name> exited with ..." lines)."""
    out = []
    for line in log_text.splitlines():
        if " exited with " in line:
            name = line.split(" exited with ", 1)[0].rsplit(" ", 1)[-1].strip("[]:")
            if name != killed:
                out.append(line.strip())
    return out


class ChaosRunner:
    def __init__(self, node: Node, cfg: ChaosConfig, stack: Stack) -> None:
        self.node, self.cfg, self.stack = node, cfg, stack
        self.live = LiveRunner(node, cfg.live, stack)
        self.flight = _Flight()
        d = cfg.live.drone_id
        node.subscribe(keys.drone_state(d), drone_pb2.DroneState, self.flight.on_state, channel=RingChannel(16))
        node.subscribe(keys.drone_pose(d), tracker_pb2.TrackedPose, self.flight.on_pose, channel=RingChannel(64))
        for name, key, kind in (
            ("drone_state", keys.drone_state(d), drone_pb2.DroneState),
            ("drone_video", keys.drone_video(d), drone_pb2.DroneVideoFrame),
            ("tracked_pose", keys.drone_pose(d), tracker_pb2.TrackedPose),
            ("rover_pose", keys.rover_pose(cfg.live.rover_id), rover_pb2.RoverPose),
        ):
            node.subscribe(key, kind, self.flight.on_any(name), channel=RingChannel(64))
        # when each service's liveliness token (re)appears: the launcher's restart is done then
        self._appeared: dict[str, float] = {}
        self._alive_cv = threading.Condition()
        prefix = node.settings.key_prefix

        def on_alive(sample: zenoh.Sample) -> None:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            try:
                service, _inst = keys.parse_alive(keys.without_prefix(prefix, str(sample.key_expr)))
            except keys.KeyError_:
                return
            with self._alive_cv:
                self._appeared[service] = time.monotonic()
                self._alive_cv.notify_all()

        self._alive_sub = node.session.liveliness().declare_subscriber(node.key(keys.ALIVE_ALL), on_alive)

    def _wait_flying(self, mission_id: str, t0: float) -> str | None:
        """The mission's state once it flies and ``kill_after_s`` have passed; None when it ended first."""
        seen = self.live.seen

        def ready() -> bool:
            m = seen.status.get(mission_id)
            if m is None:
                return False
            return m.state in ("LANDED", "FAILED", "ABORTED") or (
                m.state in FLYING and time.monotonic() - t0 >= self.cfg.kill_after_s
            )

        if not seen.wait_for(ready, self.cfg.live.mission_timeout_s):
            return None
        st = seen.status[mission_id].state
        return st if st in FLYING else None

    def _back(self, service: str, killed_t: float, timeout_s: float = 60.0) -> float | None:
        """Seconds from the kill until the service's liveliness token appeared again (None: never)."""
        with self._alive_cv:
            ok = self._alive_cv.wait_for(lambda: self._appeared.get(service, -math.inf) > killed_t, timeout_s)
            return self._appeared[service] - killed_t if ok else None

    spares_ready: float | None = None

    def wait_spares(self, want: int, timeout_s: float = 90.0) -> None:
        """Until the launcher's standbys are all ready (what a stack that has been up a while has)."""
        self.spares_ready = wait_spares(self.node, want, timeout_s)
        if self.spares_ready is None or self.spares_ready < want:
            log.warning("only %s of %d standbys ready after %.0f s", self.spares_ready, want, timeout_s)

    def one(self, service: str, seed: int) -> dict[str, Any]:
        lv = self.live
        log_start = self.stack.log_path.stat().st_size if self.stack.log_path.exists() else 0
        lv.reset(seed)
        mission_id, refused = lv.start_mission()
        row = blank_row(seed, mission_id=mission_id, refused=refused, service=service)
        row.update(back_s=None, killed_in=None, max_pose_gap_s=None, keyframes_before=None, keyframes_after=None)
        if not mission_id:
            return row
        row["spares_ready"] = self.spares_ready
        t0 = time.monotonic()
        self.flight.start()
        state = self._wait_flying(mission_id, t0)
        if state is None:
            row["error"] = "the mission ended before it flew: nothing killed"
        else:
            pid = _pid(self.node, service)
            if pid is None:
                raise LiveError(f"{service}: no heartbeat with a pid: cannot kill it")
            stats = lv.seen.stats
            row["keyframes_before"] = int(stats.keyframes) if stats is not None else None
            os.kill(pid, signal.SIGKILL)
            killed_t = time.monotonic()
            row["killed_in"], row["killed_at_s"] = state, killed_t - t0
            log.info(
                "%s (pid %d) killed in %s, %.1f s into mission %s", service, pid, state, row["killed_at_s"], mission_id
            )
            row["back_s"] = self._back(service, killed_t)
        end = lv.follow(mission_id)
        row["duration_s"] = time.monotonic() - t0
        row["max_pose_gap_s"] = self.flight.gap_now()
        with self.flight.lock:
            row["stream_gaps_s"] = dict(self.flight.max_stream_gap_s)
        last = lv.seen.status.get(mission_id)
        if last is not None:
            row["final_state"] = last.state
            row["states"] = [{"from": t.from_state, "to": t.to_state, "reason": t.reason} for t in last.history]
        row["timed_out"] = end is None
        time.sleep(self.cfg.live.settle_s)
        s = lv.score()
        if s is not None:
            row.update(landing_error_m=s.error_m, on_guard=s.on_guard, missed=not s.on_deck, offset_m=list(s.offset_m))
        row["landed"] = bool(end is not None and end.state == "LANDED" and s is not None and s.on_deck)
        stats = lv.seen.stats
        row["keyframes_after"] = int(stats.keyframes) if stats is not None else None
        # the mission carried on under its own id: the service that answers now still reports it
        row["mission_kept"] = last is not None and last.state in ("LANDED", "FAILED", "ABORTED")
        with open(self.stack.log_path, "rb") as f:
            f.seek(log_start)
            text = f.read().decode(errors="replace")
        row["other_exits"] = _exits(text, service)
        # an exception that ended a thread (a service can lose a loop and stay alive): a crash too
        row["tracebacks"] = [ln.strip() for ln in text.splitlines() if "Exception in thread" in ln]
        return row


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    backs = [r["back_s"] for r in rows if r.get("back_s") is not None]
    gaps = [r["max_pose_gap_s"] for r in rows if r.get("max_pose_gap_s") is not None]
    lost = sum(
        max(0, r["keyframes_before"] - r["keyframes_after"])
        for r in rows
        if r.get("keyframes_before") is not None and r.get("keyframes_after") is not None
    )
    return {
        "runs": rows,
        "killed": [r["service"] for r in rows if r.get("killed_in")],
        "landed": sum(bool(r["landed"]) for r in rows),
        "all_landed": all(bool(r["landed"]) for r in rows) and bool(rows),
        "landing_errors_m": [r["landing_error_m"] for r in rows],
        "max_back_s": max(backs) if backs else None,
        "not_back": [r["service"] for r in rows if r.get("killed_in") and r.get("back_s") is None],
        "crashes": sum(len(r.get("other_exits", [])) + len(r.get("tracebacks", [])) for r in rows),
        "keyframes_lost": lost,
        "max_pose_gap_s": max(gaps) if gaps else None,
        "blind_flights": sum(g > REACQUIRE_S for g in gaps),
    }


def run_chaos(cfg: ChaosConfig) -> dict[str, Any]:
    known = {s.name for s in profile_services("sim") if s.available()} | {ROUTER}
    unknown = [s for s in cfg.services if s not in known]
    if unknown:
        raise ValueError(f"unknown service(s) {', '.join(unknown)}: the sim profile runs {', '.join(sorted(known))}")
    if not (math.isfinite(cfg.kill_after_s) and cfg.kill_after_s >= 0):
        raise ValueError(f"--kill-after must be >= 0, got {cfg.kill_after_s}")
    rows: list[dict[str, Any]] = []
    t_start = time.monotonic()
    try:
        spared, _delay = spares_setting(sorted(known))  # the standbys the stack's launcher will keep
    except SetupError as exc:
        raise ValueError(str(exc)) from None
    with _workdir(cfg.live.workdir) as work:
        stack = Stack(work, stack_env(cfg.live, work))
        node: Node | None = None
        bar = tqdm(total=len(cfg.services), desc="chaos", unit="kill", file=sys.stderr)
        try:
            stack.start()
            node = open_node(stack, cfg.live.startup_timeout_s)
            wait_alive(node, stack, sorted(known), cfg.live.startup_timeout_s)
            runner = ChaosRunner(node, cfg, stack)
            with recording(cfg.record, stack.env):  # one file for every run
                for i, service in enumerate(cfg.services):
                    bar.set_postfix_str(service)
                    seed = cfg.live.seed + i
                    runner.wait_spares(len(spared))
                    try:
                        rows.append(runner.one(service, seed))
                    except LiveError as exc:
                        stack.check()
                        log.warning("%s: %s", service, exc)
                        rows.append(blank_row(seed, "NOT_RUN", service=service, error=str(exc)))
                    # every service back before the next kill
                    wait_alive(node, stack, sorted(known), cfg.live.startup_timeout_s)
                    bar.update(1)
        finally:
            bar.close()
            if node is not None:
                node.close()
            rc = stack.stop()
    out = summarise(rows)
    out.update(wall_s=time.monotonic() - t_start, stack_exit_code=rc, kill_after_s=cfg.kill_after_s)
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--services",
        default=",".join(DEFAULT_SERVICES),
        help=f"comma-separated services to kill, one mission each (default {','.join(DEFAULT_SERVICES)})",
    )
    parser.add_argument("--seed", type=int, default=0, help="world seed of the first mission")
    parser.add_argument(
        "--profile", default="short", choices=["short", "poster", "none"], help="the missions' exploration profile"
    )
    parser.add_argument("--kill-after", type=float, default=12.0, help="seconds after the start (once flying)")
    parser.add_argument("--timeout", type=float, default=240.0, help="seconds one mission may take")
    parser.add_argument("--live-dir", type=Path, default=None, help="keep the stack's folders and log here")
    parser.add_argument(
        "--record", type=Path, default=None, metavar="MCAP",
        help="record the truth, the tracked pose, drone state and mission status of every run into one MCAP",
    )  # fmt: skip
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def _rerun_private(args: argparse.Namespace) -> int:
    why = private_namespaces_available()
    if why is not None:
        print(f"resight eval chaos: {why}", file=sys.stderr)
        return 1
    argv = [sys.executable, "-m", "resight.cli", "eval", "chaos", "--services", args.services]
    argv += ["--seed", str(args.seed), "--kill-after", str(args.kill_after), "--timeout", str(args.timeout)]
    argv += ["--profile", args.profile]
    if args.live_dir is not None:
        argv += ["--live-dir", str(args.live_dir.resolve())]
    if args.record is not None:
        argv += ["--record", str(args.record.resolve())]
    if args.json:
        argv.append("--json")
    # the loopback of the new network namespace is down until brought up
    return subprocess.run(
        private_argv(["sh", "-c", 'ip link set lo up && exec "$@"', "sh", *argv]), check=False
    ).returncode


def run(args: argparse.Namespace) -> int:
    if os.environ.get(PRIVATE_ENV) != "1":
        return _rerun_private(args)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s %(name)s: %(message)s")
    services = tuple(s.strip() for s in args.services.split(",") if s.strip())
    live = replace(
        LiveConfig(runs=1), seed=args.seed, mission_timeout_s=args.timeout, workdir=args.live_dir, profile=args.profile
    )
    try:
        out = run_chaos(ChaosConfig(services=services, kill_after_s=args.kill_after, live=live, record=args.record))
    except (LiveError, ValueError) as exc:
        print(f"resight eval chaos: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(out))
        return 0 if out["all_landed"] else 1
    print(f"{'service':<14} {'killed in':<16} {'back s':>7} {'gap s':>6} {'kf':>9} {'final':<8} {'error cm':>8}")
    for r in out["runs"]:
        kf = f"{r.get('keyframes_before')}→{r.get('keyframes_after')}"
        err = r["landing_error_m"]
        back = r.get("back_s")
        print(
            f"{r['service']:<14} {str(r.get('killed_in')):<16} {'-' if back is None else f'{back:.2f}':>7} "
            f"{r.get('max_pose_gap_s') or 0:>6.2f} {kf:>9} {r['final_state']:<8} "
            f"{'-' if err is None else f'{err * 100:.1f}':>8}"
        )
    print(
        f"landed {out['landed']}/{len(out['runs'])}, crashes {out['crashes']}, keyframes lost {out['keyframes_lost']}"
    )
    return 0 if out["all_landed"] else 1
