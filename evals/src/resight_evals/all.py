"""resight eval all --out DIR: every experiment into DIR/report.md, laid out like the paper's tables.

Runs (each as ``resight eval <name> --json`` in its own process, so one failing experiment is
reported and the others still run): Table I of the simulated drone (table1-sim), Table I raw vs
fused (table1), relocalization (simulated drift and the shared ICL-NUIM frames), scene matching
(IV.A) and the landing test (IV.C), in lock-step and on the live multi-process stack on the same
seeds (``resight eval landing --live``). Then one mission run for the figures: the estimated versus true
trajectory (like Fig. 15), the landing scatter over the deck, and the rendered-versus-real image
pairs (like Fig. 11 and Fig. 14). A progress bar on stderr; the report path on stdout (or one
JSON object with ``--json``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from resight_evals import robustness, trajectories

# five ICL-NUIM frames with ground truth, shipped in the repository (data/)
ICL = Path(__file__).resolve().parents[4] / "data" / "icl_livingroom5"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, help="output folder (report.md + PNG figures)")
    parser.add_argument("--landing-runs", type=int, default=10, help="landing runs (paper: 10; aim: 50)")
    parser.add_argument("--table1-runs", type=int, default=1, help="fused Table I repetitions per movement")
    parser.add_argument("--jobs", type=int, default=1, help="parallel landing runs")
    parser.add_argument(
        "--live-runs",
        type=int,
        default=10,
        help="landing runs on the live stack, seeds 0.. as the lock-step ones (0: skip)",
    )
    parser.add_argument("--sequence", type=Path, default=None, help="TUM folder for relocalization")
    parser.add_argument("--two-drone-runs", type=int, default=2, help="two-drone sequences (0: skip)")
    parser.add_argument(
        "--robustness-runs", type=int, default=20, help="landing runs per condition of the harder world (0: skip)"
    )
    parser.add_argument(
        "--reuse",
        action="append",
        default=[],
        metavar="NAME=FILE",
        help="take an experiment's result from a saved `resight eval … --json` output instead of running "
        "it (e.g. landing=out/landing50.json); repeatable",
    )
    parser.add_argument(
        "--report-only",
        action="store_true",
        help="run nothing: rebuild DIR/report.md and the figures from DIR/results.json (and --reuse)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _experiment(args: list[str], timeout_s: float) -> dict[str, Any]:
    t0 = time.perf_counter()
    try:
        p = subprocess.run(
            [sys.executable, "-m", "resight.cli", *args, "--json"],
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=False,
        )
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout_s:.0f} s", "wall_s": timeout_s}
    out: dict[str, Any]
    try:
        out = json.loads(p.stdout.strip().splitlines()[-1]) if p.stdout.strip() else {}
    except json.JSONDecodeError:
        out = {}
    if p.returncode != 0 or not out:
        out = {"error": (p.stderr.strip().splitlines() or ["no output"])[-1][:300], **out}
    out["wall_s"] = time.perf_counter() - t0
    return out


def _reused(file: Path) -> dict[str, Any]:
    try:
        out: dict[str, Any] = json.loads(file.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        return {"error": f"--reuse: cannot read a JSON result from {file}: {exc}"}
    return {**out, "reused_from": str(file)}


def _pct(v: Any) -> str:
    return "—" if v is None else f"{float(v):.1f} %"


def _cm(v: Any) -> str:
    return "—" if v is None else f"{float(v) * 100:.1f} cm"


def _table1(sim: dict[str, Any], fused: dict[str, Any]) -> list[str]:
    lines = [
        "| Movement | Paper | Simulated drone, raw | Command-only odometry | Fused (VO + rover, Kalman) |",
        "|---|---|---|---|---|",
    ]
    fused_by = {m["name"]: m for m in fused.get("movements", [])}
    for m in sim.get("movements", []):
        f = fused_by.get(m["name"], {})
        lines.append(
            f"| {m['name']} | {_pct(m.get('paper_pct'))} | {_pct(m.get('raw_pct'))} | "
            f"{_pct(f.get('raw_pct'))} | {_pct(f.get('fused_pct'))} |"
        )
    if not sim.get("movements"):
        for name, f in fused_by.items():
            lines.append(
                f"| {name} | {_pct(f.get('paper_pct'))} | — | {_pct(f.get('raw_pct'))} | {_pct(f.get('fused_pct'))} |"
            )
    return lines


def _figures(out: Path, landing: dict[str, Any], trajectory: dict[str, Any] | None = None) -> list[str]:
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle
    from resight import vehicles
    from resight.render import render

    from resight_evals.harness import LockstepMission, RunConfig

    figs: list[str] = []
    m = LockstepMission(RunConfig(seed=1000, profile="poster"))
    r = m.run()
    if trajectory is not None and len(r.samples) >= 3:  # the same run in TUM format, its ATE / RPE by evo
        est_m, tru_m = np.array([s.est_m for s in r.samples]), np.array([s.truth_m for s in r.samples])
        trajectory.update(trajectories.export_run(out, "mission", [s.t_s for s in r.samples], est_m, tru_m))
    # Fig. 15: estimated vs true trajectory, coloured by phase
    colors = {
        "TAKEOFF": "green",
        "LEAVE_ROVER": "orange",
        "EXPLORE": "orange",
        "CAPTURE": "orange",
        "RETURN": "red",
        "APPROACH": "red",
        "OVER_DECK": "red",
        "DESCEND": "black",
        "LANDING": "black",
    }
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for ax, (i, j, xl, yl) in zip(axes, ((0, 2, "x (m)", "z (m)"), (0, 1, "x (m)", "y (m)")), strict=True):
        est = np.array([s.est_m for s in r.samples]) if r.samples else np.zeros((0, 3))
        tru = np.array([s.truth_m for s in r.samples]) if r.samples else np.zeros((0, 3))
        ax.plot(tru[:, i], tru[:, j], color="0.6", lw=3, label="truth (simulator)")
        for k, s in enumerate(r.samples[:-1]):
            ax.plot(est[k : k + 2, i], est[k : k + 2, j], color=colors.get(s.state, "blue"), lw=1.2)
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[0].set_title("side view: take-off (green), out (orange), back (red), landing (black)")
    axes[1].set_title("top view")
    p = out / "trajectory.png"
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
    figs.append(p.name)
    # landing scatter over the deck
    fig, ax = plt.subplots(figsize=(5, 5))
    h = vehicles.DECK_SIZE_M / 2
    ax.add_patch(Rectangle((-h * 100, -h * 100), 2 * h * 100, 2 * h * 100, fill=False, lw=2))
    g = h - vehicles.GUARD_THICK_M
    ax.add_patch(
        Rectangle((-g * 100, -g * 100), 2 * g * 100, 2 * g * 100, fill=False, lw=1, ls="--", color="goldenrod")
    )
    for row in landing.get("per_run", []):
        if row.get("landed"):
            x, y = row["offset_m"]
            ax.plot(y * -100, x * 100, "o", color="red" if row.get("on_guard") else "tab:blue")
    ax.plot(0, 0, "k+", ms=14)
    ax.set_xlim(-20, 20)
    ax.set_ylim(-20, 20)
    ax.set_xlabel("right of deck centre (cm)")
    ax.set_ylabel("ahead of deck centre (cm)")
    ax.set_title("landing positions on the 30 × 30 cm deck")
    p = out / "landing_scatter.png"
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
    figs.append(p.name)
    # Fig. 11: drone image vs the scene generated at the seat; Fig. 14: the drone's scene vs the rover's view
    m2 = LockstepMission(RunConfig(seed=1000))
    m2.build_map()
    drone = m2.sim.drone_image(m2.drone_id)
    gen = render(m2.pmap, m2.nominal_seat() @ m2.T_bc, m2.sim.drone_intrinsics).color
    rover, _, _ = m2.sim.rover_rgbd()
    rows = [np.hstack([drone, gen])]
    if r.scene_rgb is not None and r.scene_render_rgb is not None:
        rows.append(np.hstack([r.scene_rgb, r.scene_render_rgb]))
    rows.append(np.hstack([cv2.resize(rover, (960, 720)), np.zeros((720, 960, 3), np.uint8)]))
    pair = np.vstack(rows)
    p = out / "scene_pairs.png"
    cv2.imwrite(str(p), cv2.cvtColor(cv2.resize(pair, None, fx=0.5, fy=0.5), cv2.COLOR_RGB2BGR))
    figs.append(p.name)
    return figs


def run(args: argparse.Namespace) -> int:
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    seq = args.sequence or (ICL if ICL.is_dir() else None)
    plan: list[tuple[str, list[str], float]] = [
        ("table1_sim", ["eval", "table1-sim", "--runs", "20"], 900),
        ("table1", ["eval", "table1", "--runs", str(args.table1_runs)], 5400),
        ("relocalization_sim", ["eval", "relocalization"], 2400),
        ("scene_matching", ["eval", "scene-matching", "--seeds", "3"], 1200),
        ("landing", ["eval", "landing", "--runs", str(args.landing_runs), "--jobs", str(args.jobs)], 14400),
    ]
    if seq is not None:
        plan.insert(3, ("relocalization_tum", ["eval", "relocalization", "--sequence", str(seq)], 1200))
    if args.live_runs > 0:
        runs = str(args.live_runs)
        live_cmd = ["eval", "landing", "--live", "--runs", runs, "--seed", "0"]
        plan.append(("landing_live", live_cmd, 600 * args.live_runs))
    if args.two_drone_runs > 0:
        plan.append(("two_drones", ["eval", "landing", "--drones", "2", "--runs", str(args.two_drone_runs)], 7200))
    rob_runs = getattr(args, "robustness_runs", 0)
    if rob_runs > 0:
        plan.append(
            (
                "robustness",
                ["eval", "robustness", "--runs", str(rob_runs), "--jobs", str(args.jobs)],
                240 * rob_runs * 8,
            )
        )
    names = {name for name, _c, _t in plan}
    reuse: dict[str, Path] = {}
    for spec in args.reuse:
        name, sep, file = spec.partition("=")
        if not sep or name not in names:
            raise SystemExit(f"--reuse {spec!r}: expected NAME=FILE with NAME one of {', '.join(sorted(names))}")
        reuse[name] = Path(file)
    results: dict[str, Any] = {}
    if args.report_only:
        # re-render DIR/report.md (and the figures) from DIR/results.json, --reuse replacing entries
        try:
            results = json.loads((out / "results.json").read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise SystemExit(f"--report-only: no readable {out / 'results.json'}: {exc}") from None
        plan = [(n, c, t) for n, c, t in plan if n in reuse]
    bar = tqdm(total=len(plan) + 1, desc="eval all", unit="exp", file=sys.stderr)
    for name, cmd, timeout in plan:
        bar.set_postfix_str(name)
        # a reused result is read when its turn comes (it may still be being written when we start)
        results[name] = _reused(reuse[name]) if name in reuse else _experiment(cmd, timeout)
        bar.update(1)
    bar.set_postfix_str("figures")
    try:
        figures = _figures(out, results.get("landing", {}), results.setdefault("trajectory", {}))
    except Exception as exc:  # a figure failing must not lose the tables
        figures = []
        results["figures_error"] = str(exc)
    rob = results.get("robustness")
    rob_figure = None
    if isinstance(rob, dict) and rob.get("conditions"):
        robustness.figure(rob, out / "robustness.png")
        rob_figure = "robustness.png"
    bar.update(1)
    bar.close()
    (out / "results.json").write_text(json.dumps(results, indent=1, default=str))
    (out / "report.md").write_text("\n".join(_report(results, figures, rob_figure)) + "\n")
    summary = {
        "report": str(out / "report.md"),
        "figures": [str(out / f) for f in figures],
        "errors": {k: v["error"] for k, v in results.items() if isinstance(v, dict) and "error" in v},
    }
    print(json.dumps(summary) if args.json else summary["report"])
    return 0


def _report(res: dict[str, Any], figures: list[str], robustness_figure: str | None = None) -> list[str]:
    L = [
        "# resight — the paper's experiments, reproduced",
        "",
        "Lock-step simulation, seeded, driving the services' own pipelines; the landing test also on the live "
        "multi-process stack (`resight up --profile sim`, the same launcher as `make run`). Truth from the "
        "simulator (Open3D ray casting of the world mesh, independent of resight's renderer).",
        "",
    ]
    L += ["## Table I — error rate on single locomotion", ""]
    L += _table1(res.get("table1_sim", {}), res.get("table1", {}))
    for k in ("table1_sim", "table1"):
        if "error" in res.get(k, {}):
            L.append(f"\n_{k} failed: {res[k]['error']}_")
    L += [
        "",
        "Raw: |flown − commanded| / commanded of the simulated drone (its error model is calibrated to the "
        "paper). Fused: the same movement from a take-off with the rover's 3-D points, tracked by VO + the "
        "rover's detection in the Kalman filter of eq. (1)–(6).",
        "",
    ]
    L += ["## Relocalization (paper Fig. 5)", "", "| | final | RMS | RMS yaw |", "|---|---|---|---|"]
    for k, label in (("relocalization_sim", "simulated drive"), ("relocalization_tum", "ICL-NUIM frames")):
        r = res.get(k)
        if not r:
            continue
        if "error" in r:
            L.append(f"| {label} | failed: {r['error']} | | |")
            continue
        for part in ("raw", "corrected"):
            v = r.get(part, {})
            L.append(
                f"| {label}, {part} | {_cm(v.get('final_m'))} | {_cm(v.get('rms_m'))} | "
                f"{v.get('rms_yaw_deg', float('nan')):.2f}° |"
            )
    sm = res.get("scene_matching", {})
    L += ["", "## Scene generation and matching (IV.A, Fig. 10 vs 11)", ""]
    if not sm or "raw_view" not in sm:
        L.append(f"_failed: {sm.get('error', 'not run')}_")
    else:
        L += [
            "| | SIFT matches | inliers (same pixel, ≤ 4 px) | epipolar inliers |",
            "|---|---|---|---|",
            f"| drone image vs rover's raw view | {sm['raw_view']['matches']:.0f} | {sm['raw_view']['inliers']:.0f} |"
            f" {sm['raw_view'].get('epipolar_inliers', 0):.0f} |",
            f"| drone image vs generated scene | {sm['generated']['matches']:.0f} | "
            f"{sm['generated']['inliers']:.0f} | {sm['generated'].get('epipolar_inliers', 0):.0f} |",
            "",
            f"Seat from the brute-force offset search: worst {_cm(sm.get('seat_error_m'))}, "
            f"{sm.get('seat_error_deg', 0):.2f}° against truth (nominal seat alone: "
            f"{_cm(sm.get('nominal_seat_error_m'))}).",
        ]
    ld = res.get("landing", {})
    L += ["", "## Take-off, flight and landing (IV.C)", ""]
    if "error" in ld and not ld.get("runs"):
        L.append(f"_failed: {ld['error']}_")
    else:
        L += [
            "| | runs | mean | σ | max | success |",
            "|---|---|---|---|---|---|",
            "| paper | 10 | 13.2 cm | 5.1 cm | — | — |",
            f"| resight, lock-step | {ld.get('runs')} | {_cm(ld.get('mean_m'))} | {_cm(ld.get('std_m'))} | "
            f"{_cm(ld.get('max_m'))} | {ld.get('success_rate', 0) * 100:.0f} % |",
        ]
        live = res.get("landing_live")
        if live and "error" in live and not live.get("runs"):
            L.append(f"| resight, live stack | failed: {live['error']} | | | | |")
        elif live:
            L.append(
                f"| resight, live stack | {live.get('runs')} | {_cm(live.get('mean_m'))} | "
                f"{_cm(live.get('std_m'))} | {_cm(live.get('max_m'))} | {live.get('success_rate', 0) * 100:.0f} % |"
            )
            if ld.get("mean_m") is not None and live.get("mean_m") is not None:
                d = abs(float(live["mean_m"]) - float(ld["mean_m"]))
                L += [
                    "",
                    f"Live and lock-step on the same seeds: the means differ by {d * 100:.1f} cm. The live stack is "
                    "every service as its own process on the bus, djitellopy on the emulated Tello's UDP and "
                    "H.264, the rover base on its serial line; the lock-step run feeds the same pipelines the "
                    "messages the bus would carry.",
                ]
    two = res.get("two_drones")
    if two:
        L += ["", "## Two drones on one rover (the paper's future work)", ""]
        if "error" in two and not two.get("runs"):
            L.append(f"_failed: {two['error']}_")
        else:
            L += [
                "Drone 0 flies its mission from the deck and lands on it, then parks on the floor; drone 1 "
                "takes off from the floor beside the rover, lands on the deck, flies its own mission from "
                "the deck and lands on it again.",
                "",
                "| seed | drone 0 landing | drone 1 to the deck | drone 1 landing | both within 15 cm |",
                "|---|---|---|---|---|",
            ]
            for row in two.get("per_run", []):
                cells = []
                for k in ("drone0", "drone1_to_deck", "drone1"):
                    d = row.get(k)
                    cells.append("—" if not d else (_cm(d.get("landing_error_m")) if d.get("landed") else "missed"))
                both = "yes" if row.get("both_within_15cm") else "no"
                L.append(f"| {row.get('seed')} | {' | '.join(cells)} | {both} |")
    L += robustness.report_lines(res.get("robustness"), robustness_figure)
    L += trajectories.report_lines(res.get("trajectory"), res.get("relocalization_sim", {}).get("trajectory"))
    if figures:
        L += ["", "## Figures", ""]
        L += [f"![{f}]({f})" for f in figures]
    L += [
        "",
        "Raw results: `results.json`. Wall time per experiment: "
        + ", ".join(f"{k} {v.get('wall_s', 0):.0f} s" for k, v in res.items() if isinstance(v, dict)),
    ]
    reused = [f"{k} from `{v['reused_from']}`" for k, v in res.items() if isinstance(v, dict) and "reused_from" in v]
    if reused:
        L += ["", "Taken from saved `resight eval … --json` outputs (--reuse): " + ", ".join(reused) + "."]
    return L
