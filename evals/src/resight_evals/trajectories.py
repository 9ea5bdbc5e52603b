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


def export_run(out: Path, name: str, stamps_s: Sequence[float], est_m: F64, truth_m: F64) -> dict[str, Any]:
    """``<name>_est.tum`` and ``<name>_truth.tum`` in ``out`` and their ATE / RPE by evo (RPE over
    about one second of poses, the TUM benchmark's interval)."""
    t = np.asarray(stamps_s, np.float64)
    if len(t) < 3:
        raise ValueError(f"{name}: {len(t)} poses, too few for a trajectory error")
    est_p = write_tum(out / f"{name}_est.tum", t, est_m, comment=f"{name}: resight's fused estimate")
    ref_p = write_tum(out / f"{name}_truth.tum", t, truth_m, comment=f"{name}: the simulator's truth")
    dt = float(np.median(np.diff(t)))
    delta = max(1, int(round(1.0 / dt))) if dt > 0 and math.isfinite(dt) else 1
    res = ate_rpe(ref_p, est_p, align=True, rpe_delta=min(delta, len(t) - 1))
    res["files"] = [ref_p.name, est_p.name]
    res["rpe_delta_s"] = round(res["rpe_delta_poses"] * dt, 4)
    return res


def report_lines(res: dict[str, Any] | None) -> list[str]:
    """The report's section on a run's trajectory error (``resight eval all``), citing evo."""
    if not res:
        return []
    L = ["", "## Trajectory error (ATE / RPE by evo)", ""]
    if "ate_m" not in res:
        return L + [f"_not computed: {res.get('error', 'no trajectory')}_"]
    a, r = res["ate_m"], res["rpe_m"]
    ref, est = res["files"]
    L += [
        "| run | poses | ATE rmse | ATE mean | ATE max | RPE rmse | RPE max |",
        "|---|---|---|---|---|---|---|",
        f"| Fig. 15 mission (fused estimate vs truth) | {res['poses']} | {a['rmse'] * 100:.2f} cm | "
        f"{a['mean'] * 100:.2f} cm | {a['max'] * 100:.2f} cm | {r['rmse'] * 100:.2f} cm | {r['max'] * 100:.2f} cm |",
        "",
        f"Computed with evo (M. Grupp, https://github.com/MichaelGrupp/evo) from the TUM files beside this report "
        f"(`{ref}`, `{est}`), as published SLAM results report them (TUM RGB-D benchmark, Sturm et al., IROS "
        f"2012): ATE after {'an SE(3) (Umeyama) alignment' if res['aligned'] else 'no alignment'}, RPE over "
        f"{res['rpe_delta_poses']} poses ({res.get('rpe_delta_s', 0):g} s); translation only (the harness "
        f"records the drone's position). By hand: `evo_ape tum {ref} {est} -a`, "
        f"`evo_rpe tum {ref} {est} --delta {res['rpe_delta_poses']} --delta_unit f`.",
    ]
    return L
