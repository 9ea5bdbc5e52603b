"""resight mission run: start a mission on the live stack and wait for its outcome.

Sends MissionCommand START to the mission service, follows ``mission/status`` until the mission
ends, and scores the landing from the simulator's truth (``sim/truth/**``, present only on a
simulated stack): JSON ``{"landed", "landing_error_m", "states": [...], "duration_s"}``.

``--drones 2``: two drones take turns on the rover's one deck. Drone 0 flies its mission from the deck
and lands on it, then PARKs (flies to its waiting place and lands there); drone 1 takes off from its
waiting place (its pre-flight from there), lands on the deck, then flies its own mission from the deck
and lands on it. JSON ``{"drones": [{"id", "landed", "landing_error_m", "states", "duration_s", ...},
...]}`` (drone 1's states and duration are both its flights'; ``to_deck`` is the first's summary).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
import uuid
from typing import Any

from resight import geometry, vehicles
from resight.bus import keys
from resight.bus.node import NobodyAnswers, Node, RequestError
from resight.settings import BusSettings
from resight.v1 import mission_pb2, sim_pb2

TERMINAL = {"LANDED", "FAILED", "ABORTED"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True)
    run = sub.add_parser("run", help="start a mission and wait for it to end")
    run.add_argument("--json", action="store_true", help="print one JSON object")
    run.add_argument("--timeout", type=float, default=300.0, help="give up after this many seconds")
    run.add_argument(
        "--wait-ready",
        type=float,
        default=60.0,
        metavar="S",
        help="while the mission service is not up yet or refuses to start (no map yet, no drone video yet, ...), "
        "ask again for this long",
    )
    run.add_argument("--drone", default="0")
    run.add_argument(
        "--drones",
        type=int,
        default=1,
        choices=(1, 2),
        help="2: drone 0's mission, it parks, drone 1 from its waiting place to the deck and its mission",
    )
    run.add_argument("--rover", default="0")
    run.add_argument("--connect", default=None, help="router endpoint (default: RESIGHT_BUS_CONNECT)")
    for name, kind in (("abort", "KIND_ABORT_HOVER"), ("land", "KIND_LAND_NOW"), ("park", "KIND_PARK")):
        p = sub.add_parser(name, help=f"send {kind}")
        p.add_argument("--json", action="store_true")
        p.add_argument("--connect", default=None)
        p.add_argument("--drone", action="append", default=None, help="this drone (repeatable; default: every one)")
        p.set_defaults(kind=kind)


def _deck_error(truth: dict[str, sim_pb2.TruthPose], drone: str, rover: str) -> tuple[float, bool]:
    """(error_m, on_the_deck) of the drone's centre against the deck's centre, from the truth
    (:func:`resight.vehicles.deck_landing`: a guard counts 0.15 m)."""
    if f"drone/{drone}" not in truth or f"rover/{rover}" not in truth:
        return math.nan, False
    T_deck = geometry.pose_to_T(truth[f"rover/{rover}"].T_world_body) @ vehicles.T_base_deck()
    s = vehicles.deck_landing(T_deck, geometry.from_vec3(truth[f"drone/{drone}"].T_world_body.position_m))
    return s.error_m, s.on_deck


class Follower:
    """The mission service's statuses and the simulator's truth, followed on one node."""

    def __init__(self, node: Node, prefix: str) -> None:
        self.node = node
        self.lock = threading.Condition()
        self.status: list[mission_pb2.MissionStatus] = []
        self.truth: dict[str, sim_pb2.TruthPose] = {}

        def on_status(m: mission_pb2.MissionStatus, _k: str) -> None:
            with self.lock:
                self.status.append(m)
                self.lock.notify_all()

        def on_truth(m: sim_pb2.TruthPose, key: str) -> None:
            kind, vid = keys.parse_truth(key, prefix)
            with self.lock:
                self.truth[f"{kind}/{vid}"] = m

        node.subscribe(keys.MISSION_STATUS, mission_pb2.MissionStatus, on_status)
        node.subscribe(keys.SIM_TRUTH_ALL, sim_pb2.TruthPose, on_truth)

    def ask(
        self, cmd: mission_pb2.MissionCommand, wait_ready_s: float
    ) -> tuple[mission_pb2.MissionCommandAck | None, str]:
        """Send ``cmd`` until accepted or ``wait_ready_s`` passed: (the last ack, why there is none)."""
        t0 = time.monotonic()
        said = ""

        def say(why: str) -> None:  # each new reason once, with the time left
            nonlocal said
            if why != said:
                left = max(0.0, wait_ready_s - (time.monotonic() - t0))
                print(f"resight mission run: waiting up to {left:.0f} s more for the stack: {why}", file=sys.stderr)
                said = why

        while True:
            cmd.header.stamp_ns = time.time_ns()
            try:
                ack = self.node.request(keys.MISSION_CMD, cmd, mission_pb2.MissionCommandAck, timeout_s=10.0)
            except NobodyAnswers as exc:  # the mission service not up (yet): asked again while waiting
                if time.monotonic() - t0 > wait_ready_s:
                    return None, f"no mission service answered within {wait_ready_s:g} s: {exc}"
                say(str(exc))
                time.sleep(1.0)
                continue
            except RequestError as exc:
                return None, f"no mission service answered: {exc}"
            if ack.accepted:
                return ack, ""
            if time.monotonic() - t0 > wait_ready_s:
                if said:
                    ack.error = f"{ack.error} (still, after waiting {wait_ready_s:g} s)"
                return ack, ""
            say(ack.error)  # a stack that is still coming up: its first frames, its first map
            time.sleep(1.0)

    def mission(self, drone: str, rover: str, timeout_s: float, wait_ready_s: float) -> dict[str, Any]:
        """START drone ``drone``'s mission, follow it to its end, score its landing from the truth."""
        start = mission_pb2.MissionCommand(
            request_id=uuid.uuid4().hex,
            kind=mission_pb2.MissionCommand.KIND_START,
            drone_ids=[drone],
            rover_id=rover,
            operator="cli",
        )
        ack, missing = self.ask(start, wait_ready_s)
        if ack is None or not ack.accepted:
            why = missing if ack is None else ack.error
            return {"landed": False, "landing_error_m": None, "states": [], "duration_s": 0.0, "refused": why}
        t0 = time.monotonic()
        mine = ack.mission_id
        lost: list[str] = []

        def over() -> bool:
            for m in self.status:
                if m.mission_id == mine and m.state in TERMINAL:
                    return True
                if m.drone_id == drone and m.mission_id not in (mine, "") and m.header.stamp_ns > since_ns:
                    # (statuses sent before our START was accepted may still arrive after it)
                    lost.append(f"the mission service reports mission {m.mission_id} ({m.state}): ours is gone")
                    return True
            return False

        since_ns = time.time_ns() + 3_000_000_000
        with self.lock:
            timed_out = not self.lock.wait_for(over, timeout_s)
        time.sleep(1.5)  # the drone settles; truth keeps coming
        with self.lock:
            last = next((m for m in reversed(self.status) if m.mission_id == mine), None)
            truth = dict(self.truth)
        states = [{"from": t.from_state, "to": t.to_state, "reason": t.reason} for t in last.history] if last else []
        down = bool(last and last.state == "LANDED")
        err, on_deck = _deck_error(truth, drone, rover) if down else (math.nan, False)
        return {
            # landed = on the rover's deck (a drone that came down on the floor has not landed on the rover)
            "landed": down and (on_deck or not truth),
            "landing_error_m": None if math.isnan(err) else err,
            "states": states,
            "duration_s": time.monotonic() - t0,
            "mission_id": mine,
            "final_state": last.state if last else None,
            "timed_out": timed_out,  # not over within --timeout
            "lost": lost[0] if lost else "",
        }

    def park(self, drone: str, timeout_s: float) -> dict[str, Any]:
        """PARK drone ``drone`` and wait for its end: {"parked", "reason", "duration_s", "error_m"} (error_m:
        from the truth, how far from where it was told to wait; None off the simulator)."""
        cmd = mission_pb2.MissionCommand(
            request_id=uuid.uuid4().hex, kind=mission_pb2.MissionCommand.KIND_PARK, drone_ids=[drone], operator="cli"
        )
        t0 = time.monotonic()
        with self.lock:
            seen = len(self.status)
        ack, missing = self.ask(cmd, 10.0)
        if ack is None or not ack.accepted:
            return {"parked": False, "reason": missing if ack is None else ack.error, "duration_s": 0.0}

        def over() -> bool:
            return any(m.drone_id == drone and m.state in ("PARKED", "PARK_FAILED") for m in self.status[seen:])

        with self.lock:
            self.lock.wait_for(over, timeout_s)
            last = next((m for m in reversed(self.status[seen:]) if m.drone_id == drone), None)
        return {
            "parked": bool(last and last.state == "PARKED"),
            "reason": last.reason if last else "no status",
            "duration_s": time.monotonic() - t0,
        }


def _print_one(out: dict[str, Any], timeout_s: float) -> None:
    for s in out["states"]:
        print(f"{s['from']:>16} → {s['to']:<16} {s['reason']}")
    if out.get("refused"):
        print(f"refused: {out['refused']}")
        return
    if out["timed_out"]:
        print(f"mission not over within {timeout_s:.0f} s (last state {out['final_state']})")
    if out["lost"]:
        print(out["lost"])
    err = out["landing_error_m"]
    err_txt = "-" if err is None else f"{err * 100:.1f} cm"
    print(f"landed: {out['landed']}, landing error: {err_txt}, {out['duration_s']:.0f} s")


def two_drones(f: Follower, args: argparse.Namespace) -> dict[str, Any]:
    """Drone 0's mission, its PARK, drone 1 from its waiting place onto the deck and its own mission."""
    r0 = f.mission("0", args.rover, args.timeout, args.wait_ready)
    parked = f.park("0", args.timeout) if r0["landed"] else {"parked": False, "reason": "drone 0 did not land"}
    d0 = {"id": "0", **r0, "parked": parked}
    to_deck = f.mission("1", args.rover, args.timeout, 30.0) if parked["parked"] else None
    if to_deck is not None and to_deck["landed"]:
        r1 = f.mission("1", args.rover, args.timeout, 30.0)
        d1 = {
            "id": "1",
            **r1,
            "states": to_deck["states"] + r1["states"],
            "duration_s": to_deck["duration_s"] + r1["duration_s"],
            "to_deck": {k: to_deck[k] for k in ("landed", "landing_error_m", "duration_s", "final_state")},
        }
    else:
        why = "drone 0 was not parked" if to_deck is None else "drone 1 did not reach the deck"
        d1 = {"id": "1", "landed": False, "landing_error_m": None, "states": [], "duration_s": 0.0, "refused": why}
        if to_deck is not None:
            d1 |= {"states": to_deck["states"], "duration_s": to_deck["duration_s"], "to_deck": to_deck}
    return {"drones": [d0, d1]}


def run(args: argparse.Namespace) -> int:
    bus = BusSettings(connect=[args.connect]) if args.connect else BusSettings()
    with Node(bus) as node:
        if args.action != "run":
            cmd = mission_pb2.MissionCommand(
                request_id=uuid.uuid4().hex,
                kind=mission_pb2.MissionCommand.Kind.Value(args.kind),
                drone_ids=args.drone or [],
                operator="cli",
            )
            try:
                ack = node.request(keys.MISSION_CMD, cmd, mission_pb2.MissionCommandAck)
            except RequestError as exc:
                print(f"resight mission {args.action}: {exc}", file=sys.stderr)
                return 1
            out = {"accepted": ack.accepted, "error": ack.error}
            print(json.dumps(out) if args.json else out)
            return 0 if ack.accepted else 1
        f = Follower(node, bus.key_prefix)
        if args.drones == 2:
            two = two_drones(f, args)
            if args.json:
                print(json.dumps(two))
            else:
                for d in two["drones"]:
                    print(f"-- drone {d['id']}")
                    _print_one({"timed_out": False, "lost": "", **d}, args.timeout)
            return 0 if all(d["landed"] for d in two["drones"]) else 1
        out = f.mission(args.drone, args.rover, args.timeout, args.wait_ready)
        if out.get("refused") and not args.json:
            print(f"refused: {out['refused']}")
            return 1
        if args.json:
            print(json.dumps(out))
        else:
            _print_one(out, args.timeout)
        return 0 if out["landed"] else 1
