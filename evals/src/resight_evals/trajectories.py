"""Trajectories in TUM format and their ATE / RPE by ``evo`` (the field's tool), so resight's figures
can be set beside published ones (TUM RGB-D benchmark, Sturm et al. 2012; evo, Grupp 2017).

TUM format: one pose a line, ``timestamp tx ty tz qx qy qz qw`` (seconds, metres, a unit quaternion
Hamilton x y z w), ``#`` comments. The same files go into ``evo_ape tum ref.tum est.tum -a`` /
``evo_rpe tum ref.tum est.tum --delta 15 --delta_unit f`` to reproduce a figure by hand.

- ATE (absolute trajectory error): the estimate's positions against the reference's at associated
  stamps, after a rigid (SE(3), Umeyama) alignment of the estimate to the reference when ``align``.
- RPE (relative pose error): the error of each motion over ``delta`` poses (drift per that interval),
  which no alignment changes.
Both on the translation part (metres): the harness's samples carry the drone's position only.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from evo.core import metrics, sync  # type: ignore[import-untyped]
from evo.core.trajectory import PoseTrajectory3D  # type: ignore[import-untyped]
from evo.main_ape import ape  # type: ignore[import-untyped]
from evo.main_rpe import rpe  # type: ignore[import-untyped]
from evo.tools import file_interface  # type: ignore[import-untyped]

F64 = npt.NDArray[np.float64]


def write_tum(
    path: Path, stamps_s: Sequence[float] | F64, positions_m: F64, quats_xyzw: F64 | None = None, comment: str = ""
) -> Path:
    """Write a TUM trajectory (identity orientations when ``quats_xyzw`` is None); stamps must
    increase. Returns ``path``."""
    t = np.asarray(stamps_s, np.float64).reshape(-1)
    p = np.asarray(positions_m, np.float64).reshape(-1, 3)
    q = np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1)) if quats_xyzw is None else np.asarray(quats_xyzw, np.float64)
    if not (len(t) == len(p) == len(q)):
        raise ValueError(f"{len(t)} stamps, {len(p)} positions, {len(q)} orientations: one each per pose")
    if len(t) > 1 and not np.all(np.diff(t) > 0):
        raise ValueError(f"{path}: stamps must increase")
    if not (np.isfinite(t).all() and np.isfinite(p).all() and np.isfinite(q).all()):
        raise ValueError(f"{path}: a stamp, position or orientation is not finite")
    lines = [f"# {c}" for c in comment.splitlines()] + ["# timestamp tx ty tz qx qy qz qw"]
    lines += [" ".join(f"{v:.9f}" for v in (t[i], *p[i], *q[i])) for i in range(len(t))]
    path.write_text("\n".join(lines) + "\n")
    return path


def read_tum(path: Path) -> PoseTrajectory3D:
    traj: PoseTrajectory3D = file_interface.read_tum_trajectory_file(str(path))
    return traj


def _stats(result: Any) -> dict[str, float]:
    return {k: float(result.stats[k]) for k in ("rmse", "mean", "median", "std", "min", "max")}


def ate_rpe(
    ref_path: Path, est_path: Path, *, align: bool = True, rpe_delta: int = 1, max_diff_s: float = 0.01
) -> dict[str, Any]:
    """ATE and RPE (translation, metres) of ``est_path`` against ``ref_path`` by evo: its
    association of stamps (within ``max_diff_s``), its Umeyama alignment (``align``), its statistics
    (rmse, mean, median, std, min, max)."""
    if rpe_delta < 1:
        raise ValueError(f"rpe_delta must be >= 1 pose, got {rpe_delta}")
    try:
        ref, est = sync.associate_trajectories(read_tum(ref_path), read_tum(est_path), max_diff=max_diff_s)
    except sync.SyncException as exc:
        raise ValueError(f"{est_path} and {ref_path}: fewer than 2 poses associated ({exc})") from None
    if ref.num_poses < 2:
        raise ValueError(f"{est_path} and {ref_path}: fewer than 2 poses associated within {max_diff_s} s")
    a = ape(
        copy.deepcopy(ref),
        copy.deepcopy(est),
        pose_relation=metrics.PoseRelation.translation_part,
        align=align,
        correct_scale=False,
    )
    r = rpe(
        copy.deepcopy(ref),
        copy.deepcopy(est),
        pose_relation=metrics.PoseRelation.translation_part,
        delta=rpe_delta,
        delta_unit=metrics.Unit.frames,
        all_pairs=False,
    )
    return {
        "tool": "evo",
        "poses": int(ref.num_poses),
        "aligned": align,
        "ate_m": _stats(a),
        "rpe_m": _stats(r),
        "rpe_delta_poses": rpe_delta,
    }


def quats_xyzw(poses: F64) -> F64:
    """Unit quaternions (x, y, z, w) of the rotations of rigid transforms (N, 4, 4), by evo's conversion."""
    T = np.asarray(poses, np.float64)
    traj = PoseTrajectory3D(poses_se3=list(T), timestamps=np.arange(len(T), dtype=np.float64))
    wxyz = np.asarray(traj.orientations_quat_wxyz, np.float64)
    out: F64 = wxyz[:, [1, 2, 3, 0]]
    return out


def export_run(
    out: Path, name: str, stamps_s: Sequence[float], est: F64, truth: F64, *, what: str = "resight's fused estimate"
) -> dict[str, Any]:
    """``<name>_est.tum`` and ``<name>_truth.tum`` in ``out`` and their ATE / RPE by evo (RPE over
    about one second of poses, the TUM benchmark's interval). ``est`` and ``truth``: positions (N, 3)
    or whole poses (N, 4, 4; their orientations go into the files too)."""
    t = np.asarray(stamps_s, np.float64)
    if len(t) < 3:
        raise ValueError(f"{name}: {len(t)} poses, too few for a trajectory error")
    files = []
    for arr, suffix, comment in ((truth, "truth", "the simulator's truth"), (est, "est", what)):
        a = np.asarray(arr, np.float64)
        if a.ndim == 3:
            files.append(write_tum(out / f"{name}_{suffix}.tum", t, a[:, :3, 3], quats_xyzw(a), f"{name}: {comment}"))
        else:
            files.append(write_tum(out / f"{name}_{suffix}.tum", t, a, comment=f"{name}: {comment}"))
    ref_p, est_p = files
    dt = float(np.median(np.diff(t)))
    delta = max(1, int(round(1.0 / dt))) if dt > 0 and math.isfinite(dt) else 1
    res = ate_rpe(ref_p, est_p, align=True, rpe_delta=min(delta, len(t) - 1))
    res["files"] = [ref_p.name, est_p.name]
    res["rpe_delta_s"] = round(res["rpe_delta_poses"] * dt, 4)
    return res


def _row(label: str, res: dict[str, Any]) -> str:
    a, r = res["ate_m"], res["rpe_m"]
    return (
        f"| {label} | {res['poses']} | {a['rmse'] * 100:.2f} cm | {a['mean'] * 100:.2f} cm | {a['max'] * 100:.2f} cm | "
        f"{r['rmse'] * 100:.2f} cm | {r['max'] * 100:.2f} cm | {res.get('rpe_delta_s', 0):g} s |"
    )


def report_lines(mission: dict[str, Any] | None, rover: dict[str, Any] | None = None) -> list[str]:
    """The report's section on trajectory errors (``resight eval all``), citing evo: the Fig. 15
    mission's drone (``mission``: one :func:`export_run` result) and the rover's simulated drive
    (``rover``: ``{"raw": …, "corrected": …}`` of ``resight eval relocalization``)."""
    rows: list[tuple[str, dict[str, Any]]] = []
    errors: list[str] = []
    for label, res in (
        ("drone, Fig. 15 mission: fused estimate", mission),
        ("rover, simulated drive: wheel odometry", (rover or {}).get("raw")),
        ("rover, simulated drive: relocalized", (rover or {}).get("corrected")),
    ):
        if res and "ate_m" in res:
            rows.append((label, res))
        elif res:
            errors.append(f"_{label}: not computed: {res.get('error', 'no trajectory')}_")
    if not rows and not errors:
        return []
    L = ["", "## Trajectory error (ATE / RPE by evo)", ""]
    if rows:
        L += [
            "| trajectory vs the simulator's truth | poses | ATE rmse | ATE mean | ATE max | RPE rmse | RPE max "
            "| RPE over |",
            "|---|---|---|---|---|---|---|---|",
        ]
        L += [_row(label, res) for label, res in rows]
        ref, est = rows[0][1]["files"]
        L += [
            "",
            "Computed with evo (M. Grupp, https://github.com/MichaelGrupp/evo) from TUM files (`timestamp tx ty tz "
            "qx qy qz qw`), as published SLAM results report them (TUM RGB-D benchmark, Sturm et al., IROS 2012): "
            "ATE after an SE(3) (Umeyama) alignment, RPE over about one second of poses, translation only (the "
            "drone's samples carry its position alone). The drone's files are beside this report; by hand: "
            f"`evo_ape tum {ref} {est} -a`, `evo_rpe tum {ref} {est} --delta {rows[0][1]['rpe_delta_poses']} "
            "--delta_unit f`.",
        ]
    return L + errors
