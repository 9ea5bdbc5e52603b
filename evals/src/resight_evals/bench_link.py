"""resight bench link: what crosses the link between the rover and the ground station during a mission with
the dashboard open, and the render round trip the tracker sees, without and with latency added each way.

Each configuration runs on fresh hosts (:class:`resight_evals.two_hosts.TwoHosts`: the rover and ground
profiles in two network namespaces joined by a veth pair, the routers' link through the user-space proxy,
the simulator beside the rover), first with nothing added, then with ``--latency-ms`` (default 50) added
each way from the start. Once every service of both hosts is alive, a websocket client on the ground host
connects to the dashboard's ``/ws`` as a browser tab does and reads everything it is sent; then one seeded
mission (START accepted → terminal state) is flown and measured:

- ``rover_to_ground_Bps`` / ``ground_to_rover_Bps``: bytes the proxy forwarded each way during the
  mission, per wall second (Zenoh's framing included: what a Wi-Fi link would carry above TCP).
- ``render_rtt_ms``: the tracker's heartbeat counters ``tracker.render_ms_p50`` / ``_p99`` (queued →
  answer in hand, over its last 2048 renders: all of this mission's, since its hosts are fresh) in the
  first heartbeat after the mission ended; ``render_rtt_<N>ms_ms`` the same with N ms added each way.
  ``runs[].render`` says how many renders were asked for and how many were answered by the ground's
  renderer, rendered in-process instead (the fallback when the answer is late) or failed — a round trip
  that fell back to the local renderer is not the link's.
- ``runs[].veth_*_Bps``: the kernel's byte counters of the rover's end of the veth pair over the same
  window (IP and TCP headers and ACKs included): a second count of the same link.
- ``runs[].by_key``: which keys crossed and how big, from the services' heartbeats: per key subscribed
  on one host and published on the other, the publishers' bytes and messages per second (what the link
  carries) and what the subscribers received (see :func:`crossing`); what is left of the proxy's figure
  is Zenoh's framing, liveliness and the queries' answers (renders, map), which no counter lists.
- ``runs[]``: per configuration the mission's outcome, the dashboard's bytes to the viewer, start-up time.

``--json`` prints one JSON object. The hosts need private namespaces: run outside them, this command
re-runs itself under ``unshare`` (see :func:`resight_evals.two_hosts.private_argv`).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import zenoh
from resight.bus import keys
from resight.bus.channels import FifoChannel
from resight.launcher.profiles import profile_services
from resight.v1 import health_pb2

from resight_evals.bench_live import Probe
from resight_evals.landing_live import LiveConfig, LiveError, LiveRunner, _workdir
from resight_evals.two_hosts import (
    PRIVATE_ENV,
    DashboardViewer,
    TwoHosts,
    link_rates,
    private_argv,
    private_namespaces_available,
    veth_bytes,
)

log = logging.getLogger(__name__)

AIM_ROVER_TO_GROUND_BPS = 2e6  # issue 16: rover → ground ≤ 2 MB/s with the dashboard open


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--latency-ms", type=float, default=50.0, help="added each way in the second run (default 50)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the missions' world")
    parser.add_argument("--timeout", type=float, default=240.0, help="seconds one mission may take")
    parser.add_argument("--live-dir", type=Path, default=None, help="keep the hosts' folders and logs here")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def _counter(hb: health_pb2.ServiceHealth | None, name: str) -> float | None:
    return None if hb is None else hb.counters.get(name)


def _wait_heartbeat(probe: Probe, service: str, after_ns: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with probe.lock:
            if any(h.header.stamp_ns > after_ns for h in probe.heartbeats.get(service, [])):
                return True
        time.sleep(0.1)
    return False


def _key_traffic(probe: Probe, services: list[str], t0_ns: int, t1_ns: int, outgoing: bool) -> dict[str, Any]:
    """Per key, bytes and messages per second the services published (``outgoing``) or received in
    [t0, t1], from their heartbeats' own counters; a key several of them received counts once (a router
    sends one copy over a link), the largest. Received bytes are counted for the samples a subscriber took
    from its ring channel; those it dropped arrived too and are added at the mean size of those taken."""
    out: dict[str, Any] = {}
    for svc in services:
        pair = probe.window(svc, t0_ns, t1_ns)
        if pair is None:
            continue
        a, b = pair
        dt = (b.header.stamp_ns - a.header.stamp_ns) / 1e9
        before = {(r.key, r.outgoing): r for r in a.rates}
        for r in b.rates:
            if r.outgoing != outgoing or dt <= 0:
                continue
            r0 = before.get((r.key, r.outgoing))
            n_bytes = r.bytes - (r0.bytes if r0 is not None else 0)
            count = r.count - (r0.count if r0 is not None else 0)
            dropped = r.dropped - (r0.dropped if r0 is not None else 0)
            # a subscriber counts bytes of the samples it took; those its ring channel dropped crossed too
            arrived = n_bytes * (count + dropped) / count if count > 0 else 0.0
            key = keys.without_prefix(probe.prefix, r.key) if probe.prefix else r.key
            entry = out.setdefault(key, {"Bps": 0.0, "hz": 0.0, "dropped_hz": 0.0, "services": []})
            entry["services"].append(svc)
            if arrived / dt > entry["Bps"]:
                entry.update(Bps=arrived / dt, hz=(count + dropped) / dt, dropped_hz=dropped / dt)
    return dict(sorted(out.items(), key=lambda kv: -float(kv[1]["Bps"])))


def _intersects(a: str, b: str) -> bool:
    return bool(zenoh.KeyExpr(a).intersects(zenoh.KeyExpr(b)))


def crossing(probe: Probe, t0_ns: int, t1_ns: int) -> dict[str, Any]:
    """Per key a service of one host subscribed to and a service of the other published: what its
    subscribers received (``received_*``, see :func:`_key_traffic`) and what its publishers put
    (``published_*``). A router forwards every sample a remote subscription matches, so the link carries
    about ``published_Bps`` even when the subscriber admits fewer (the dashboard's camera gate discards
    frames above ``IMAGE_MAX_HZ`` on arrival, uncounted). Queries' answers are in no counter: the
    tracker's renders and the map's answers travel ground → rover unlisted."""
    hosts = {"rover": ["sim"] + [s.name for s in profile_services("rover")]}
    hosts["ground"] = [s.name for s in profile_services("ground")]
    pub = {h: _key_traffic(probe, svcs, t0_ns, t1_ns, True) for h, svcs in hosts.items()}
    sub = {h: _key_traffic(probe, svcs, t0_ns, t1_ns, False) for h, svcs in hosts.items()}

    def one_way(src: str, dst: str) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, got in sub[dst].items():
            puts = [v for k, v in pub[src].items() if _intersects(key, k)]
            if not puts:
                continue
            out[key] = {
                "published_Bps": sum(float(v["Bps"]) for v in puts),
                "published_hz": sum(float(v["hz"]) for v in puts),
                "publishers": sorted({svc for v in puts for svc in v["services"]}),
                "received_Bps": got["Bps"],
                "received_hz": got["hz"],
                "received_dropped_hz": got["dropped_hz"],
                "subscribers": got["services"],
            }
        return dict(sorted(out.items(), key=lambda kv: -max(kv[1]["published_Bps"], kv[1]["received_Bps"])))

    return {"rover_to_ground": one_way("rover", "ground"), "ground_to_rover": one_way("ground", "rover")}


def measure(workdir: Path, latency_s: float, cfg: LiveConfig) -> dict[str, Any]:
    """One configuration on fresh hosts: the dashboard open, one mission, what crossed the link."""
    hosts = TwoHosts(workdir, cfg, latency_s=latency_s)
    with hosts:
        startup_s = hosts.wait_alive()
        node = hosts.node
        assert node is not None
        probe = Probe(node.settings.key_prefix, cfg.drone_id)
        node.subscribe(keys.HEALTH_ALL, health_pb2.ServiceHealth, probe.on_health, channel=FifoChannel(256))
        runner = LiveRunner(node, cfg, hosts.rover)
        viewer = DashboardViewer(hosts.ground.pid).start()
        try:
            mission_id, refused = runner.start_mission()
            if not mission_id:
                raise LiveError(f"the mission never started: {refused}")
            c0, v0, e0, t0_ns = hosts.link.counters(), viewer.counts(), veth_bytes(), time.time_ns()
            end = runner.follow(mission_id)
            c1, v1, e1, t1_ns = hosts.link.counters(), viewer.counts(), veth_bytes(), time.time_ns()
            time.sleep(cfg.settle_s)
            landing = runner.score()
            # the tracker's first heartbeat after the end (1 Hz) closes the window
            probe_ok = _wait_heartbeat(probe, "tracker", t1_ns, 5.0)
        finally:
            viewer.close()
        hosts.check()
    with probe.lock:
        beats = list(probe.heartbeats.get("tracker", []))
    before = [h for h in beats if h.header.stamp_ns <= t0_ns]
    after = [h for h in beats if h.header.stamp_ns > t1_ns]
    a = before[-1] if before else None
    b = after[0] if after else (beats[-1] if beats else None)

    def delta(name: str) -> int | None:
        x0, x1 = _counter(a, name) or 0.0, _counter(b, name)
        return None if x1 is None else int(x1 - x0)

    last = runner.seen.status.get(mission_id)
    rates = link_rates(c0, c1)
    seconds = rates["seconds"]
    return {
        "latency_ms_each_way": 1000.0 * latency_s,
        **rates,
        "rover_to_ground_bytes": c1.down_bytes - c0.down_bytes,
        "ground_to_rover_bytes": c1.up_bytes - c0.up_bytes,
        "link_connections": c1.connections,
        # the kernel's count of the same link (IP + TCP headers, ACKs): a check on the proxy's
        "veth_rover_to_ground_Bps": (e1[0] - e0[0]) / seconds if seconds > 0 else None,
        "veth_ground_to_rover_Bps": (e1[1] - e0[1]) / seconds if seconds > 0 else None,
        "by_key": crossing(probe, t0_ns, t1_ns),
        "render": {
            "rtt_ms": {"p50": _counter(b, "tracker.render_ms_p50"), "p99": _counter(b, "tracker.render_ms_p99")},
            "requests": delta("tracker.render_requests"),
            "remote": delta("tracker.remote_renders"),
            "local": delta("tracker.local_renders"),
            "failed": delta("tracker.failed_renders"),
            "stale": delta("tracker.stale_renders"),
            "heartbeat_after_end": probe_ok,
        },
        "dashboard": {
            "viewer_bytes": v1[0] - v0[0],
            "viewer_messages": v1[1] - v0[1],
            "viewer_Bps": (v1[0] - v0[0]) / seconds if seconds > 0 else None,
        },
        "mission": {
            "final_state": None if last is None else last.state,
            "timed_out": end is None,
            "landed": bool(end is not None and end.state == "LANDED" and landing is not None and landing.on_deck),
            "landing_error_m": None if landing is None else landing.error_m,
            "states": [] if last is None else [t.to_state for t in last.history],
        },
        "startup_s": startup_s,
    }


def run_bench(latency_ms: float, seed: int, mission_timeout_s: float, workdir: Path | None) -> dict[str, Any]:
    if not (math.isfinite(latency_ms) and latency_ms >= 0):
        raise ValueError(f"--latency-ms must be >= 0, got {latency_ms}")
    cfg = LiveConfig(runs=1, seed=seed, mission_timeout_s=mission_timeout_s)
    runs = []
    with _workdir(workdir) as work:
        for name, lat_ms in (("plain", 0.0), (f"latency_{latency_ms:g}ms", latency_ms)):
            log.info("link bench: %s (%g ms each way)", name, lat_ms)
            runs.append({"name": name, **measure(work / name, lat_ms / 1000.0, cfg)})
    plain, slow = runs
    return {
        "rover_to_ground_Bps": plain["rover_to_ground_Bps"],
        "ground_to_rover_Bps": plain["ground_to_rover_Bps"],
        "render_rtt_ms": plain["render"]["rtt_ms"],
        f"render_rtt_{latency_ms:g}ms_ms": slow["render"]["rtt_ms"],
        "aim_rover_to_ground_Bps": AIM_ROVER_TO_GROUND_BPS,
        "runs": runs,
    }


def _rerun_private(args: argparse.Namespace) -> int:
    """This command again, inside private namespaces (its stdout is ours)."""
    why = private_namespaces_available()
    if why is not None:
        print(f"resight bench link: {why}", file=sys.stderr)
        return 1
    argv = [sys.executable, "-m", "resight.cli", "bench", "link", "--latency-ms", str(args.latency_ms)]
    argv += ["--seed", str(args.seed), "--timeout", str(args.timeout)]
    if args.live_dir is not None:
        argv += ["--live-dir", str(args.live_dir.resolve())]
    if args.json:
        argv.append("--json")
    return subprocess.run(private_argv(argv), check=False).returncode


def run(args: argparse.Namespace) -> int:
    if os.environ.get(PRIVATE_ENV) != "1":
        return _rerun_private(args)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s %(name)s: %(message)s")
    try:
        out = run_bench(args.latency_ms, args.seed, args.timeout, args.live_dir)
    except (LiveError, ValueError) as exc:
        print(f"resight bench link: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(out))
        return 0
    for r in out["runs"]:
        rtt = r["render"]["rtt_ms"]
        print(
            f"{r['name']}: rover → ground {r['rover_to_ground_Bps'] / 1e6:.2f} MB/s, ground → rover "
            f"{r['ground_to_rover_Bps'] / 1e6:.2f} MB/s over {r['seconds']:.0f} s; render p50 {rtt['p50']} ms, "
            f"p99 {rtt['p99']} ms; mission {r['mission']['final_state']}"
        )
    return 0
