"""resight mission run: start a mission on the live stack and wait for its outcome.

Sends MissionCommand START to the mission service, follows ``mission/status`` until the mission
ends, and scores the landing from the simulator's truth (``sim/truth/**``, present only on a
simulated stack): JSON ``{"landed", "landing_error_m", "states": [...], "duration_s"}``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
import uuid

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
    run.add_argument("--rover", default="0")
    run.add_argument("--connect", default=None, help="router endpoint (default: RESIGHT_BUS_CONNECT)")
    for name, kind in (("abort", "KIND_ABORT_HOVER"), ("land", "KIND_LAND_NOW")):
        p = sub.add_parser(name, help=f"send {kind}")
        p.add_argument("--json", action="store_true")
        p.add_argument("--connect", default=None)
        p.set_defaults(kind=kind)


def _deck_error(truth: dict[str, sim_pb2.TruthPose], drone: str, rover: str) -> tuple[float, bool]:
    """(error_m, on_the_deck) of the drone's centre against the deck's centre, from the truth
    (:func:`resight.vehicles.deck_landing`: a guard counts 0.15 m)."""
    if f"drone/{drone}" not in truth or f"rover/{rover}" not in truth:
        return math.nan, False
    T_deck = geometry.pose_to_T(truth[f"rover/{rover}"].T_world_body) @ vehicles.T_base_deck()
    s = vehicles.deck_landing(T_deck, geometry.from_vec3(truth[f"drone/{drone}"].T_world_body.position_m))
    return s.error_m, s.on_deck


def run(args: argparse.Namespace) -> int:
    bus = BusSettings(connect=[args.connect]) if args.connect else BusSettings()
    with Node(bus) as node:
        if args.action != "run":
            ack = node.request(
                keys.MISSION_CMD,
                mission_pb2.MissionCommand(
                    request_id=uuid.uuid4().hex,
                    kind=mission_pb2.MissionCommand.Kind.Value(args.kind),
                    operator="cli",
                ),
                mission_pb2.MissionCommandAck,
            )
            out = {"accepted": ack.accepted, "error": ack.error}
            print(json.dumps(out) if args.json else out)
            return 0 if ack.accepted else 1
        status: list[mission_pb2.MissionStatus] = []
        truth: dict[str, sim_pb2.TruthPose] = {}
        done = threading.Event()
        ours: list[str] = []  # the mission id once START is accepted
        since: list[float] = []  # when START was accepted
        lost: list[str] = []  # why our mission is gone (a mission service that came back without it)

        def on_status(m: mission_pb2.MissionStatus, _k: str) -> None:
            status.append(m)
            if not ours:
                return
            if m.mission_id == ours[0] and m.state in TERMINAL:
                done.set()
            elif m.mission_id != ours[0] and m.drone_id == args.drone and time.monotonic() - since[0] > 3.0:
                # (a status sent just before our START was accepted may still arrive after it)
                lost.append(f"the mission service reports mission {m.mission_id or '-'} ({m.state}): ours is gone")
                done.set()

        def on_truth(m: sim_pb2.TruthPose, key: str) -> None:
            kind, vid = keys.parse_truth(key, bus.key_prefix)
            truth[f"{kind}/{vid}"] = m

        node.subscribe(keys.MISSION_STATUS, mission_pb2.MissionStatus, on_status)
        node.subscribe(keys.SIM_TRUTH_ALL, sim_pb2.TruthPose, on_truth)
        t0 = time.monotonic()
        start = mission_pb2.MissionCommand(
            request_id=uuid.uuid4().hex,
            kind=mission_pb2.MissionCommand.KIND_START,
            drone_ids=[args.drone],
            rover_id=args.rover,
            operator="cli",
        )
        waited = False
        while True:
            start.header.stamp_ns = time.time_ns()
            try:
                ack = node.request(keys.MISSION_CMD, start, mission_pb2.MissionCommandAck, timeout_s=10.0)
            except NobodyAnswers as exc:  # the mission service not up (yet): asked again while waiting
                if time.monotonic() - t0 > args.wait_ready:
                    print(f"resight mission run: no mission service answered: {exc}", file=sys.stderr)
                    return 1
                if not waited:
                    print(f"resight mission run: waiting for the stack: {exc}", file=sys.stderr)
                    waited = True
                time.sleep(1.0)
                continue
            except RequestError as exc:
                print(f"resight mission run: no mission service answered: {exc}", file=sys.stderr)
                return 1
            if ack.accepted or time.monotonic() - t0 > args.wait_ready:
                break
            if not waited:  # a stack that is still coming up: its first frames, its first map
                print(f"resight mission run: waiting for the stack: {ack.error}", file=sys.stderr)
                waited = True
            time.sleep(1.0)
        t0 = time.monotonic()
        if not ack.accepted:
            out = {
                "landed": False,
                "landing_error_m": None,
                "states": [],
                "duration_s": 0.0,
                "refused": ack.error,
            }
            print(json.dumps(out) if args.json else f"refused: {ack.error}")
            return 1
        since.append(time.monotonic())
        ours.append(ack.mission_id)
        timed_out = not done.wait(args.timeout)
        time.sleep(1.5)  # the drone settles; truth keeps coming
        last = next((s for s in reversed(status) if s.mission_id == ack.mission_id), None)
        states = [{"from": t.from_state, "to": t.to_state, "reason": t.reason} for t in last.history] if last else []
        down = bool(last and last.state == "LANDED")
        err, on_deck = _deck_error(truth, args.drone, args.rover) if down else (math.nan, False)
        # landed = on the rover's deck (a drone that came down on the floor has not landed on the rover)
        landed = down and (on_deck or not truth)
        out = {
            "landed": landed,
            "landing_error_m": None if math.isnan(err) else err,
            "states": states,
            "duration_s": time.monotonic() - t0,
            "mission_id": ack.mission_id,
            "final_state": last.state if last else None,
            "timed_out": timed_out,  # not over within --timeout
            "lost": lost[0] if lost else "",
        }
        if args.json:
            print(json.dumps(out))
        else:
            for s in states:
                print(f"{s['from']:>16} → {s['to']:<16} {s['reason']}")
            if timed_out:
                print(f"mission not over within {args.timeout:.0f} s (last state {out['final_state']})")
            if lost:
                print(lost[0])
            print(f"landed: {landed}, landing error: {err * 100:.1f} cm, {out['duration_s']:.0f} s")
        return 0 if landed else 1
