"""``resight sim run`` (the sim service in the foreground) and ``resight sim tello`` (one emulated
Tello, standalone, for testing a Tello client without a drone)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from resight import logs
from resight.runtime import install_stop_signals, run_service

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="what", required=True)
    sub.add_parser("run", help="run the simulator service in the foreground (settings: RESIGHT_SIM_*)")
    t = sub.add_parser("tello", help="one emulated Tello on UDP (loopback, or its own address in a namespace)")
    t.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to listen on: loopback (default 127.0.0.1) or one of 198.18.0.0/15 inside a network namespace",
    )
    t.add_argument(
        "--port",
        type=int,
        default=9889,
        help="UDP command port (default 9889: djitellopy binds 8889 itself on the same address; on an address "
        "of its own, 8889 as a real Tello)",
    )
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--time-scale", type=float, default=1.0)
    t.add_argument("--video-fps", type=int, default=30)
    t.add_argument("--render-hz", type=float, default=15.0, help="fresh camera renders per second")
    t.add_argument("--seated", action="store_true", help="start on the rover's deck (default: on the floor)")
    b = sub.add_parser(
        "board-views",
        help="photos of a calibration board by the simulated drone camera (for resight calibrate camera)",
    )
    b.add_argument("--out", type=Path, required=True, help="folder for the PNGs (made if missing)")
    b.add_argument("--board", default="chessboard:9x6:0.04", help="chessboard:COLSxROWS:SQUARE_M (inner corners)")
    b.add_argument("--views", type=int, default=20, help="board poses")
    b.add_argument("--seed", type=int, default=0, help="the world's and the poses' seed")


def run(args: argparse.Namespace) -> int:
    if args.what == "run":
        from resight_sim.service import SimService
        from resight_sim.settings import SimSettings

        settings = SimSettings()
        run_service("sim", lambda node: SimService(node, settings))
        return 0
    if args.what == "board-views":
        return _board_views(args)
    return _tello(args)


def _board_views(args: argparse.Namespace) -> int:
    """The drone held still 1 m ahead of the rover, the board shown to its camera at seeded poses; its
    pictures through the simulated lens and sensor (RESIGHT_SIM_CAMERA_*), one PNG each."""
    import cv2

    from resight_sim import props
    from resight_sim.lockstep import SimConfig, Simulation

    logs.configure("sim-board-views")
    try:
        board = props.parse_board(args.board)
    except ValueError as exc:
        log.error("%s", exc)
        return 2
    sim = Simulation(SimConfig(seed=args.seed, drones=1, board=board))
    args.out.mkdir(parents=True, exist_ok=True)
    for k, (rgb, _) in enumerate(sim.board_views("0", args.views, args.seed)):
        cv2.imwrite(str(args.out / f"board{k:03d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    log.info("%d board views in %s (lens %s)", args.views, args.out, sim.drone_camera_model.name)
    return 0


def _tello(args: argparse.Namespace) -> int:
    from resight_sim.lockstep import SimConfig, Simulation
    from resight_sim.realtime import RealtimeRunner
    from resight_sim.tello.emulator import TelloEmulator, check_host

    logs.configure("sim-tello")
    try:
        check_host(args.host)
    except ValueError as exc:
        log.error("%s", exc)
        return 2
    sim = Simulation(SimConfig(seed=args.seed, drones=1))
    if not args.seated:
        sim.drone("0").place(1.0, 0.0, 0.0, 0.0)  # in front of the rover, on the floor
        sim.step(1e-3)
    runner = RealtimeRunner(sim, args.time_scale)
    emu = TelloEmulator(runner, "0", args.host, args.port, video_fps=args.video_fps, render_hz=args.render_hz)
    stop = install_stop_signals()
    runner.start()
    emu.start()
    log.info("emulated Tello ready on udp %s:%d", args.host, emu.port)
    try:
        stop.wait()
    finally:
        emu.close()
        runner.close()
    return 0
