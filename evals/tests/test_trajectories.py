"""TUM export and evo's ATE / RPE on trajectory pairs whose errors are known in closed form."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from resight_evals.trajectories import ate_rpe, export_run, read_tum, report_lines, write_tum


def circle(n: int = 40) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n) * 0.1
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return t, np.stack([np.cos(a), np.sin(a), 0.5 + 0.2 * np.sin(2 * a)], axis=1)


def test_tum_round_trip(tmp_path: Path) -> None:
    t, p = circle()
    traj = read_tum(write_tum(tmp_path / "a.tum", t, p, comment="two\nlines"))
    assert traj.num_poses == len(t)
    np.testing.assert_allclose(traj.timestamps, t, atol=1e-9)
    np.testing.assert_allclose(traj.positions_xyz, p, atol=1e-9)
    np.testing.assert_allclose(traj.orientations_quat_wxyz, np.tile([1.0, 0, 0, 0], (len(t), 1)))


def test_ate_and_rpe_of_known_pairs(tmp_path: Path) -> None:
    t, ref = circle()
    ref_p = write_tum(tmp_path / "ref.tum", t, ref)
    # a constant 0.3 m offset: ATE 0.3 m unaligned, 0 aligned; no motion is wrong, so RPE is 0
    shifted = write_tum(tmp_path / "shift.tum", t, ref + [0.3, 0.0, 0.0])
    raw = ate_rpe(ref_p, shifted, align=False)
    assert raw["poses"] == 40 and raw["ate_m"]["rmse"] == pytest.approx(0.3, abs=1e-9)
    assert raw["ate_m"]["max"] == pytest.approx(0.3, abs=1e-9)
    assert raw["rpe_m"]["rmse"] == pytest.approx(0.0, abs=1e-9)
    assert ate_rpe(ref_p, shifted, align=True)["ate_m"]["rmse"] == pytest.approx(0.0, abs=1e-6)
    # ±0.1 m alternating along x: every pose 0.1 m off, every one-pose motion 0.2 m off, two-pose 0
    sign = np.where(np.arange(len(t)) % 2 == 0, 1.0, -1.0)
    zigzag = write_tum(tmp_path / "zig.tum", t, ref + np.outer(sign, [0.1, 0.0, 0.0]))
    z1 = ate_rpe(ref_p, zigzag, align=False, rpe_delta=1)
    assert z1["ate_m"]["rmse"] == pytest.approx(0.1, abs=1e-9)
    assert z1["rpe_m"]["rmse"] == pytest.approx(0.2, abs=1e-9) and z1["rpe_m"]["min"] == pytest.approx(0.2, abs=1e-9)
    assert ate_rpe(ref_p, zigzag, align=False, rpe_delta=2)["rpe_m"]["rmse"] == pytest.approx(0.0, abs=1e-9)
    # seeded noise: ATE rmse is the rms of the per-pose error norms (a second implementation)
    noise = np.random.default_rng(7).normal(0.0, 0.05, ref.shape)
    noisy = write_tum(tmp_path / "noisy.tum", t, ref + noise)
    expect = float(np.sqrt(np.mean(np.sum(noise**2, axis=1))))
    assert ate_rpe(ref_p, noisy, align=False)["ate_m"]["rmse"] == pytest.approx(expect, rel=1e-9)


def test_export_run_writes_both_files_and_a_one_second_rpe(tmp_path: Path) -> None:
    t = np.arange(60) / 15.0
    _, ref = circle(60)
    res = export_run(tmp_path, "mission", t, ref + [0.0, 0.0, 0.05], ref)
    assert res["files"] == ["mission_truth.tum", "mission_est.tum"] and res["rpe_delta_poses"] == 15
    assert res["rpe_delta_s"] == pytest.approx(1.0) and res["ate_m"]["rmse"] == pytest.approx(0.0, abs=1e-6)
    assert (tmp_path / "mission_est.tum").read_text().startswith("# mission: resight's fused estimate")


def test_bad_trajectories_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="stamps must increase"):
        write_tum(tmp_path / "x.tum", [0.0, 0.0], np.zeros((2, 3)))
    with pytest.raises(ValueError, match="not finite"):
        write_tum(tmp_path / "x.tum", [0.0, 1.0], np.array([[0, 0, 0], [np.nan, 0, 0]], float))
    a = write_tum(tmp_path / "a.tum", [0.0, 1.0, 2.0], np.zeros((3, 3)))
    b = write_tum(tmp_path / "b.tum", [10.0, 11.0, 12.0], np.zeros((3, 3)))
    with pytest.raises(ValueError, match="fewer than 2 poses associated"):
        ate_rpe(a, b)


def test_the_report_cites_evo_with_the_figures(tmp_path: Path) -> None:
    t = np.arange(30) / 15.0
    _, ref = circle(30)
    mission = export_run(tmp_path, "mission", t, ref + [0.0, 0.02, 0.0], ref)
    lines = "\n".join(report_lines(mission, {"raw": mission, "corrected": {"error": "boom"}}))
    assert "| drone, Fig. 15 mission: fused estimate | 30 | 0.00 cm |" in lines  # a constant offset aligned away
    assert "| rover, simulated drive: wheel odometry | 30 | 0.00 cm |" in lines
    assert lines.endswith("_rover, simulated drive: relocalized: not computed: boom_")
    assert "evo (M. Grupp" in lines and "`evo_ape tum mission_truth.tum mission_est.tum -a`" in lines
    assert report_lines(None) == [] and report_lines(None, {}) == []


def test_whole_poses_keep_their_orientation(tmp_path: Path) -> None:
    t = np.arange(20) / 5.0
    yaw = np.linspace(0.0, np.pi, 20)
    T = np.tile(np.eye(4), (20, 1, 1))
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = np.cos(yaw), -np.sin(yaw), np.sin(yaw), np.cos(yaw)
    T[:, 0, 3], T[:, 1, 3] = np.cos(yaw), np.sin(yaw)
    res = export_run(tmp_path, "rover", t, T, T, what="odometry")
    assert res["ate_m"]["rmse"] == pytest.approx(0.0, abs=1e-9) and res["rpe_delta_poses"] == 5
    traj = read_tum(tmp_path / "rover_est.tum")
    # a yaw of θ about z: (x, y, z, w) = (0, 0, sin θ/2, cos θ/2), read back as w x y z
    np.testing.assert_allclose(traj.orientations_quat_wxyz[-1], [0.0, 0.0, 0.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(
        traj.orientations_quat_wxyz[10], [np.cos(yaw[10] / 2), 0, 0, np.sin(yaw[10] / 2)], atol=1e-9
    )
