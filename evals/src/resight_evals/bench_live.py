"""resight bench live: does the live stack keep its rates on this machine while a mission flies?

The stack is started exactly as ``make run`` starts it (``resight up --profile sim``, one OS process per
service; see :mod:`resight_evals.landing_live` for the scratch folders and the world reset). Seeded
missions (the default exploration profile, ``short``) are flown one after the other until at least
``--seconds`` of mission time (START accepted → terminal state) have been measured; every figure covers
those windows only (the world resets between missions are left out).

Where each figure comes from — the services' own accounts, not a second wiring:

- ``streams``: each service's heartbeat (``ServiceHealth``, 1 Hz) carries, per key, how many messages it
  published or received and how many its ring channels dropped. Per window the first and the last
  heartbeat inside it are differenced; ``hz`` is the publisher's rate, ``consumers`` each subscriber's
  receive rate and drops (``dropped``: their sum). ``nominal_hz`` is what the hardware delivers at the
  stack's settings (Tello video 30 fps, state 10 Hz; the rover camera at ``RESIGHT_SIM_CAMERA_HZ``;
  odometry at the base's feedback rate; a tracked pose per video frame; mission status at its rate).
- ``tracker``: ``frames_in`` the drone frames the tracker received, ``frames_decoded`` those it decoded
  (an H.264 stream: all but the units waiting for a key frame), ``frames_processed`` those its pipeline
  took (``frames_skipped``: decoded while a newer frame waited, not tracked), ``frames_tracked`` those that
  updated a track (after the hand-over); ``latency_ms`` from the drone frame's stamp (drone_link, when
  its last datagram arrived) to this benchmark receiving the ``TrackedPose`` for it.
- ``render``: renders the tracker asked for and their latency as it sees them (queued → answer), its
  heartbeat's percentiles over its last 2048 renders.
- ``cpu_pct``: CPU time of each service's process (``/proc/<pid>/stat``, threads included) per wall
  second, 100 = one core; ``launcher`` is the launcher with the Zenoh router in it. ``idle_pct``: the
  machine's idle share (``/proc/stat``, all cores). ``rover_profile_cpu_pct``: the sum over the ``rover``
  profile's services. ``sim_realtime_factor``: simulated seconds (truth stamps) per wall second.

``--json`` prints one JSON object; the stack listens on its fixed ports (router 7447, Tello
8889/8890/11111, dashboard 8765): run it where no other stack runs, e.g.
``unshare -rn sh -c 'ip link set lo up; exec resight bench live --json'``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from resight.bus import keys
from resight.bus.channels import FifoChannel
from resight.bus.node import Node
from resight.launcher.cli_up import spares_setting
from resight.launcher.profiles import profile_services
from resight.launcher.status import wait_spares
from resight.v1 import health_pb2, tracker_pb2

from resight_evals.landing_live import (
    LiveConfig,
    LiveError,
    LiveRunner,
    Stack,
    _workdir,
    blank_row,
    open_node,
    stack_env,
    wait_alive,
)

log = logging.getLogger(__name__)

CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=60.0, help="mission time to measure (default 60 s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first mission's world")
    parser.add_argument("--timeout", type=float, default=300.0, help="seconds one mission may take")
    parser.add_argument("--live-dir", type=Path, default=None, help="keep the stack's folders and log here")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")


# --- what the machine says ------------------------------------------------------------------
def proc_cpu_s(pid: int) -> float | None:
    """CPU seconds (user + system, all threads) of a process; None when it is gone."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as f:
            text = f.read()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()  # after "pid (comm) ": state is fields[0]
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def machine_cpu() -> tuple[float, float]:
    """(idle, total) jiffies of all cores since boot (``/proc/stat``; iowait counts as idle)."""
    with open("/proc/stat", encoding="ascii") as f:
        parts = f.readline().split()
    vals = [float(v) for v in parts[1:]]
    idle = vals[3] + (vals[4] if len(vals) > 4 else 0.0)
    return idle, sum(vals[:8])


def percentiles(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"p50": None, "p99": None}
    a = np.asarray(values, np.float64)
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99))}


# --- what the stack says ---------------------------------------------------------------------
@dataclass
class Probe:
    """Heartbeats of every service and the drone's tracked poses, as they arrive."""

    prefix: str
    drone_id: str
    lock: threading.Lock = field(default_factory=threading.Lock)
    heartbeats: dict[str, list[health_pb2.ServiceHealth]] = field(default_factory=dict)
    pose_latency_ms: list[float] = field(default_factory=list)
    measuring: bool = False

    def on_health(self, m: health_pb2.ServiceHealth, _key: str) -> None:
        with self.lock:
            self.heartbeats.setdefault(m.service, []).append(m)

    def on_pose(self, m: tracker_pb2.TrackedPose, _key: str) -> None:
        now_ns = time.time_ns()
        if self.measuring and m.header.stamp_ns > 0:
            with self.lock:
                self.pose_latency_ms.append((now_ns - m.header.stamp_ns) / 1e6)

    def pids(self) -> dict[str, int]:
        with self.lock:
            return {s: hb[-1].pid for s, hb in self.heartbeats.items() if hb}

    def window(self, service: str, t0_ns: int, t1_ns: int) -> tuple[health_pb2.ServiceHealth, ...] | None:
        """The first and the last heartbeat of ``service`` stamped inside [t0, t1]."""
        with self.lock:
            inside = [h for h in self.heartbeats.get(service, []) if t0_ns <= h.header.stamp_ns <= t1_ns]
        if len(inside) < 2:
            return None
        return inside[0], inside[-1]


@dataclass
class Window:
    t0_ns: int
    t1_ns: int
    wall_s: float
    cpu_s: dict[str, float]  # per service (and "launcher")
    idle_jiffies: float
    total_jiffies: float
    sim_s: float  # simulated time that passed (truth stamps)


@dataclass
class _Edge:
    t_ns: int
    t_mono: float
    cpu: dict[str, float | None]
    idle: float
    total: float
    truth_ns: int | None


def _edge(pids: dict[str, int], runner: LiveRunner, rover_id: str) -> _Edge:
    idle, total = machine_cpu()
    with runner.seen.lock:
        truth = runner.seen.truth.get(f"rover/{rover_id}")
    return _Edge(
        time.time_ns(),
        time.monotonic(),
        {s: proc_cpu_s(p) for s, p in pids.items()},
        idle,
        total,
        None if truth is None else truth.header.stamp_ns,
    )


def _window(a: _Edge, b: _Edge) -> Window:
    cpu = {}
    for s, c0 in a.cpu.items():
        c1 = b.cpu.get(s)
        if c0 is not None and c1 is not None:
            cpu[s] = c1 - c0
    sim_s = (b.truth_ns - a.truth_ns) / 1e9 if a.truth_ns is not None and b.truth_ns is not None else math.nan
    return Window(a.t_ns, b.t_ns, b.t_mono - a.t_mono, cpu, b.idle - a.idle, b.total - a.total, sim_s)


# --- nominal rates ---------------------------------------------------------------------------
def nominal_rates(drone_id: str, rover_id: str) -> dict[str, tuple[float, str]]:
    """key (unprefixed) → (nominal Hz, the service that publishes it), at the stack's settings."""
    from resight_drone_link.settings import DroneLinkSettings
    from resight_mission.settings import MissionSettings
    from resight_sim.settings import SimSettings

    sim, link, mission = SimSettings(), DroneLinkSettings(), MissionSettings()
    return {
        keys.sim_camera(rover_id): (sim.camera_hz, "sim"),
        keys.rover_rgbd(rover_id): (sim.camera_hz, "rover_sensing"),
        keys.rover_odom(rover_id): (sim.ugv_hz, "rover_sensing"),
        keys.drone_state(drone_id): (link.state_rate_hz, "drone_link"),
        keys.drone_video(drone_id): (float(sim.video_fps), "drone_link"),
        keys.drone_pose(drone_id): (float(sim.video_fps), "tracker"),
        keys.MISSION_STATUS: (mission.status_rate_hz, "mission"),
    }


def _unprefixed(prefix: str, key: str) -> str:
    return keys.without_prefix(prefix, key) if prefix else key


def stream_figures(probe: Probe, windows: list[Window], nominal: dict[str, tuple[float, str]]) -> dict[str, Any]:
    """Per stream: the publisher's rate and each consumer's receive rate and drops over the windows."""
    services = sorted(probe.heartbeats)
    acc: dict[tuple[str, str, bool], list[float]] = {}  # (service, key, outgoing) → [count, dropped, seconds]
    for w in windows:
        for s in services:
            pair = probe.window(s, w.t0_ns, w.t1_ns)
            if pair is None:
                continue
            a, b = pair
            dt = (b.header.stamp_ns - a.header.stamp_ns) / 1e9
            before = {(r.key, r.outgoing): r for r in a.rates}
            for r in b.rates:
                r0 = before.get((r.key, r.outgoing))
                c0, d0 = (r0.count, r0.dropped) if r0 is not None else (0, 0)
                k = (s, _unprefixed(probe.prefix, r.key), r.outgoing)
                v = acc.setdefault(k, [0.0, 0.0, 0.0])
                v[0] += r.count - c0
                v[1] += r.dropped - d0
                v[2] += dt
    out: dict[str, Any] = {}
    for key, (nom, publisher) in nominal.items():
        pub = acc.get((publisher, key, True))
        consumers = {
            s: {"hz": v[0] / v[2] if v[2] > 0 else None, "count": int(v[0]), "dropped": int(v[1])}
            for (s, k, outgoing), v in sorted(acc.items())
            if k == key and not outgoing
        }
        out[key] = {
            "nominal_hz": nom,
            "hz": pub[0] / pub[2] if pub is not None and pub[2] > 0 else None,
            "publisher": publisher,
            "dropped": sum(c["dropped"] for c in consumers.values()),
            "consumers": consumers,
        }
    return out


def _counter_delta(probe: Probe, service: str, name: str, windows: list[Window]) -> float:
    total = 0.0
    for w in windows:
        pair = probe.window(service, w.t0_ns, w.t1_ns)
        if pair is not None:
            total += pair[1].counters.get(name, 0.0) - pair[0].counters.get(name, 0.0)
    return total


def summarise(
    probe: Probe,
    windows: list[Window],
    nominal: dict[str, tuple[float, str]],
    drone_id: str,
    rows: list[dict[str, Any]],
) -> dict[str, Any]:
    seconds = sum(w.wall_s for w in windows)
    streams = stream_figures(probe, windows, nominal)
    video = streams[keys.drone_video(drone_id)]
    frames_in = video["consumers"].get("tracker", {}).get("count", 0)
    processed = _counter_delta(probe, "tracker", "tracker.frames_seen", windows)
    tracker_hb = probe.heartbeats.get("tracker", [])
    last = tracker_hb[-1] if tracker_hb else None
    cpu_total: dict[str, float] = {}
    for w in windows:
        for s, cpu_s in w.cpu_s.items():
            cpu_total[s] = cpu_total.get(s, 0.0) + cpu_s
    cpu_pct = {s: 100.0 * c / seconds for s, c in sorted(cpu_total.items())} if seconds > 0 else {}
    rover_services = [s.name for s in profile_services("rover")]
    idle = sum(w.idle_jiffies for w in windows)
    total = sum(w.total_jiffies for w in windows)
    sim_s = [w.sim_s for w in windows if math.isfinite(w.sim_s)]
    with probe.lock:
        lat = list(probe.pose_latency_ms)
    return {
        "seconds": seconds,
        "missions": len(windows),
        "cores": os.cpu_count(),
        "streams": streams,
        "tracker": {
            "frames_in": int(frames_in),
            "frames_decoded": int(_counter_delta(probe, "tracker", "tracker.frames_decoded", windows)),
            "frames_processed": int(processed),
            "frames_skipped": int(_counter_delta(probe, "tracker", "tracker.frames_skipped", windows)),
            "frames_tracked": int(_counter_delta(probe, "tracker", "tracker.frames_tracked", windows)),
            "frames_nominal": int(round((video["nominal_hz"] or 0.0) * seconds)),
            "processed_ratio": processed / ((video["nominal_hz"] or math.nan) * seconds) if seconds > 0 else None,
            "pose_hz": streams[keys.drone_pose(drone_id)]["hz"],
            "latency_ms": percentiles(lat),
            "poses_timed": len(lat),
        },
        "render": {
            "requests": int(_counter_delta(probe, "tracker", "tracker.render_requests", windows)),
            "local": int(_counter_delta(probe, "tracker", "tracker.local_renders", windows)),
            "failed": int(_counter_delta(probe, "tracker", "tracker.failed_renders", windows)),
            "latency_ms": {
                "p50": None if last is None else last.counters.get("tracker.render_ms_p50"),
                "p99": None if last is None else last.counters.get("tracker.render_ms_p99"),
            },
        },
        "cpu_pct": cpu_pct,
        "rover_profile_cpu_pct": sum(cpu_pct.get(s, 0.0) for s in rover_services),
        "rover_profile": rover_services,
        "idle_pct": 100.0 * idle / total if total > 0 else None,
        "sim_realtime_factor": sum(sim_s) / sum(w.wall_s for w in windows if math.isfinite(w.sim_s)) if sim_s else None,
        "per_mission": rows,
    }


# --- the run ---------------------------------------------------------------------------------
def run_bench(seconds: float, seed: int, mission_timeout_s: float, workdir: Path | None) -> dict[str, Any]:
    if not (math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"--seconds must be > 0, got {seconds}")
    cfg = LiveConfig(runs=1, seed=seed, mission_timeout_s=mission_timeout_s, workdir=workdir)
    services = [s.name for s in profile_services("sim") if s.available()]
    windows: list[Window] = []
    rows: list[dict[str, Any]] = []
    probe: Probe | None = None
    startup_s = math.nan
    with _workdir(cfg.workdir) as work:
        stack = Stack(work, stack_env(cfg, work))
        node: Node | None = None
        try:
            stack.start()
            node = open_node(stack, cfg.startup_timeout_s)
            startup_s = wait_alive(node, stack, services, cfg.startup_timeout_s)
            # the launcher's standbys warm up outside the measured windows (they then only wait)
            wait_spares(node, len(spares_setting(services)[0]), cfg.startup_timeout_s)
            probe = Probe(node.settings.key_prefix, cfg.drone_id)
            node.subscribe(keys.HEALTH_ALL, health_pb2.ServiceHealth, probe.on_health, channel=FifoChannel(256))
            node.subscribe(
                keys.drone_pose(cfg.drone_id), tracker_pb2.TrackedPose, probe.on_pose, channel=FifoChannel(256)
            )
            runner = LiveRunner(node, cfg, stack)
            nominal = nominal_rates(cfg.drone_id, cfg.rover_id)
            i = 0
            while sum(w.wall_s for w in windows) < seconds:
                s = seed + i
                i += 1
                log.info("mission %d (seed %d); %.0f of %.0f s measured", i, s, sum(w.wall_s for w in windows), seconds)
                try:
                    runner.reset(s)
                    mission_id, refused = runner.start_mission()
                except LiveError as exc:
                    stack.check()
                    rows.append(blank_row(s, "NOT_RUN", error=str(exc)))
                    if i >= 3 and not windows:
                        raise
                    continue
                if not mission_id:
                    rows.append(blank_row(s, refused=refused))
                    continue
                pids = probe.pids()
                pids["launcher"] = stack.proc.pid if stack.proc is not None else -1
                a = _edge(pids, runner, cfg.rover_id)
                probe.measuring = True
                end = runner.follow(mission_id)
                probe.measuring = False
                b = _edge(pids, runner, cfg.rover_id)
                windows.append(_window(a, b))
                last = runner.seen.status.get(mission_id)
                row = blank_row(s, mission_id=mission_id)
                row["duration_s"] = windows[-1].wall_s
                row["timed_out"] = end is None
                if last is not None:
                    row["final_state"] = last.state
                    row["states"] = [t.to_state for t in last.history]
                time.sleep(cfg.settle_s)  # outside the window: the drone comes to rest, then it is scored
                landing = runner.score()
                if landing is not None:
                    row.update(landing_error_m=landing.error_m, missed=not landing.on_deck)
                row["landed"] = bool(
                    end is not None and end.state == "LANDED" and landing is not None and landing.on_deck
                )
                rows.append(row)
            time.sleep(1.5)  # the heartbeats that close the last window
        finally:
            if node is not None:
                node.close()
            rc = stack.stop()
    if probe is None or not windows:
        raise LiveError(f"no mission was measured: {rows}")
    out = summarise(probe, windows, nominal, cfg.drone_id, rows)
    out.update(startup_s=startup_s, stack_exit_code=rc, services=services)
    return out


def run(args: argparse.Namespace) -> int:
    try:
        out = run_bench(args.seconds, args.seed, args.timeout, args.live_dir)
    except (LiveError, ValueError) as exc:
        print(f"resight bench live: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(out))
        return 0
    t = out["tracker"]
    print(
        f"{out['seconds']:.0f} s over {out['missions']} missions: tracker took {t['frames_processed']} of "
        f"{t['frames_nominal']} frames, pose latency p99 {t['latency_ms']['p99']} ms; idle {out['idle_pct']:.0f} %"
    )
    for key, s in out["streams"].items():
        print(f"  {key}: {s['hz']} Hz (nominal {s['nominal_hz']}), dropped {s['dropped']}")
    for svc, pct in out["cpu_pct"].items():
        print(f"  {svc}: {pct:.0f} % of a core")
    return 0
