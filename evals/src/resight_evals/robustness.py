"""resight eval robustness: the landing mission under each condition of the harder world alone and all
together (issue 13, item 5).

Each row is a condition of :mod:`resight_sim.conditions` (``RESIGHT_SIM_LIGHTING``, ``FURNITURE``,
``HOVER_DRIFT``, ``GUSTS``, ``GROUND_EFFECT``, ``BATTERY_SAG``) at ``--strength`` with every other condition
off, plus ``none`` (every condition off: the reference) and ``all`` (every condition at ``--strength``). The
drone camera is whatever its ``RESIGHT_SIM_CAMERA_*`` settings say in every row (by default the published
Tello lens and the nominal sensor). A run is ``resight eval landing``'s lock-step mission (the services' own
pipelines in :class:`resight_evals.harness.LockstepMission`, the "short" profile, the drone put on its seat
by hand) on seed ``--seed + k``; every row flies the same seeds, run ``k`` of every row before run ``k + 1``
of any, so that a cut-short evaluation still has as many runs in each row.

``--json``: ``{"conditions": [{"name", "strength", "runs", "success_rate", "mean_m", "max_m", "std_m",
"errors_m", "seeds"}, ...], "runs", "seed", "strength", "per_run": [...]}``; success is a landing on the deck
(a footprint on a guard counts 0.15 m, the paper's rule, and is a success; off the deck is not, nor is a run
that raised: its row carries the ``error``).
``--checkpoint FILE`` writes the same object after every run.
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

ROWS_NAMES = ("none", "lighting", "furniture", "hover_drift", "gusts", "ground_effect", "battery_sag", "all")


def rows(strength: str) -> list[tuple[str, dict[str, str]]]:
    """(row name, condition strengths) of the matrix."""
    from resight_sim.conditions import CONDITIONS

    out: list[tuple[str, dict[str, str]]] = [("none", {})]
    out += [(c, {c: strength}) for c in CONDITIONS]
    out.append(("all", dict.fromkeys(CONDITIONS, strength)))
    return out


def one_run(seed: int, name: str, strengths: dict[str, str], profile: str = "short") -> dict[str, Any]:
    """One lock-step landing mission of ``seed`` with these conditions, as ``resight eval landing``'s row."""
    from resight_mission.machine import mission_config
    from resight_sim.conditions import Conditions
    from resight_sim.lockstep import SimConfig, Simulation

    from resight_evals.harness import LockstepMission, RunConfig
    from resight_evals.landing import _fly

    sim = Simulation(SimConfig(seed=seed, drones=1, conditions=Conditions.of(**strengths)))
    m = LockstepMission(RunConfig(seed=seed, profile=profile, mission=mission_config(profile)), sim=sim)
    m._place_by_hand()
    row = _fly(m, seed)
    row["condition"] = name
    row["props_changed"] = sorted(sim.world.prop_changes)
    return row


def summarise(per_run: list[dict[str, Any]], strength: str, names: list[str], runs: int, seed: int) -> dict[str, Any]:
    conds = []
    for name in names:
        rs = [r for r in per_run if r["condition"] == name]
        ok = [r for r in rs if r["landed"] and not r["missed"]]
        errs = [float(r["landing_error_m"]) for r in ok]
        conds.append(
            {
                "name": name,
                "strength": "off" if name == "none" else strength,
                "runs": len(rs),
                "success_rate": len(ok) / len(rs) if rs else None,
                "mean_m": float(np.mean(errs)) if errs else None,
                "max_m": float(np.max(errs)) if errs else None,
                "std_m": float(np.std(errs)) if errs else None,
                "errors_m": errs,
                "seeds": sorted(int(r["seed"]) for r in rs),
            }
        )
    return {"conditions": conds, "runs": runs, "seed": seed, "strength": strength, "per_run": per_run}


def evaluate(
    runs: int,
    seed: int,
    strength: str,
    jobs: int = 1,
    only: list[str] | None = None,
    checkpoint: Path | None = None,
    profile: str = "short",
) -> dict[str, Any]:
    if runs < 1:
        raise ValueError(f"--runs must be >= 1, got {runs}")
    if strength not in ("nominal", "harder"):
        raise ValueError(f"--strength must be nominal or harder, got {strength!r}")
    table = rows(strength)
    if only:
        unknown = [n for n in only if n not in ROWS_NAMES]
        if unknown:
            raise ValueError(f"--conditions: unknown {', '.join(unknown)} (expected some of {', '.join(ROWS_NAMES)})")
        table = [r for r in table if r[0] in only]
    names = [n for n, _ in table]
    todo = [(seed + k, n, s) for k in range(runs) for n, s in table]  # run k of every row before run k + 1
    per_run: list[dict[str, Any]] = []
    bar = tqdm(total=len(todo), desc="robustness", unit="run", file=sys.stderr)

    def done(row: dict[str, Any]) -> None:
        per_run.append(row)
        bar.update(1)
        if checkpoint is not None:
            checkpoint.write_text(json.dumps(summarise(per_run, strength, names, runs, seed)))

    def failed(s: int, n: str, exc: Exception) -> dict[str, Any]:
        # a run that raises is a failed landing (and says why), not the end of the matrix
        return {"seed": s, "condition": n, "landed": False, "missed": True, "landing_error_m": None, "error": repr(exc)}

    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = [(s, n, pool.submit(one_run, s, n, c, profile)) for s, n, c in todo]
            for s, n, f in futures:
                try:
                    done(f.result())
                except Exception as exc:  # noqa: BLE001 (recorded in the row)
                    done(failed(s, n, exc))
    else:
        for s, n, c in todo:
            try:
                done(one_run(s, n, c, profile))
            except Exception as exc:  # noqa: BLE001 (recorded in the row)
                done(failed(s, n, exc))
    bar.close()
    return summarise(per_run, strength, names, runs, seed)


def _cm(v: Any) -> str:
    return "—" if v is None else f"{float(v) * 100:.1f} cm"


def report_lines(res: dict[str, Any] | None, figure: str | None = None) -> list[str]:
    """The matrix as a Markdown section (``resight eval all``'s report)."""
    L = ["", "## Robustness: the landing under a harder world (issue 13)", ""]
    if not res:
        return []
    if "error" in res and not res.get("conditions"):
        return [*L, f"_failed: {res['error']}_"]
    L += [
        f"Each condition alone at `{res.get('strength')}`, then all together (`RESIGHT_SIM_*`, "
        "`resight_sim.conditions`); the same seeds in every row; the drone camera at its defaults. "
        "Aims: each condition 100 % on the deck and mean ≤ 5 cm; all together ≥ 95 % and ≤ 8 cm.",
        "",
        "| condition | strength | runs | on the deck | mean | max |",
        "|---|---|---|---|---|---|",
    ]
    for c in res.get("conditions", []):
        sr = c.get("success_rate")
        L.append(
            f"| {c['name']} | {c['strength']} | {c['runs']} | {'—' if sr is None else f'{sr * 100:.0f} %'} | "
            f"{_cm(c.get('mean_m'))} | {_cm(c.get('max_m'))} |"
        )
    if figure:
        L += ["", f"![{figure}]({figure})"]
    return L


def figure(res: dict[str, Any], path: Path) -> None:
    """Each row's landing errors (dots), mean (bar) and success rate (label)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conds = res.get("conditions", [])
    fig, ax = plt.subplots(figsize=(9, 4))
    for i, c in enumerate(conds):
        errs = np.asarray(c.get("errors_m") or [], np.float64) * 100
        if len(errs):
            ax.bar(i, float(np.mean(errs)), color="tab:blue", alpha=0.35)
            jitter = np.random.default_rng(i).uniform(-0.2, 0.2, len(errs))
            ax.plot(i + jitter, errs, "o", ms=3, color="tab:blue")
        sr = c.get("success_rate")
        ax.text(i, 0.5, "—" if sr is None else f"{sr * 100:.0f} %", ha="center", va="bottom", fontsize=8)
    ax.axhline(5, color="goldenrod", ls="--", lw=1, label="aim per condition (5 cm)")
    ax.axhline(8, color="red", ls=":", lw=1, label="aim all together (8 cm)")
    ax.axhline(13.2, color="0.5", ls="-.", lw=1, label="paper's real system (13.2 cm)")
    ax.set_xticks(range(len(conds)), [c["name"] for c in conds], rotation=20)
    ax.set_ylabel("landing error (cm)")
    ax.set_title(f"landing under each condition ({res.get('strength')}); labels: on the deck")
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", type=int, default=20, help="seeded runs per condition (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="first seed")
    parser.add_argument("--strength", default="nominal", choices=("nominal", "harder"))
    parser.add_argument("--jobs", type=int, default=1, help="runs in parallel processes")
    parser.add_argument(
        "--conditions",
        default="",
        help=f"comma-separated rows to run (default all: {','.join(ROWS_NAMES)})",
    )
    parser.add_argument("--checkpoint", type=Path, default=None, help="write the result so far here after every run")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    only = [c for c in args.conditions.split(",") if c] or None
    try:
        res = evaluate(args.runs, args.seed, args.strength, args.jobs, only, args.checkpoint)
    except ValueError as exc:
        print(f"resight eval robustness: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(res))
        return 0
    for c in res["conditions"]:
        sr = c["success_rate"]
        print(
            f"{c['name']:<14} {c['strength']:<8} {c['runs']:>3} runs  on the deck "
            f"{'-' if sr is None else f'{sr * 100:3.0f} %'}  mean {_cm(c['mean_m'])}  max {_cm(c['max_m'])}"
        )
    return 0
