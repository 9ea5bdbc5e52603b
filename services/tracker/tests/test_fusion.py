"""The fusion filter against closed forms (a hand-computed cycle, the Riccati steady state) and simulated
flights with missing measurements."""

from __future__ import annotations

import math

import numpy as np
import pytest
from resight_tracker.fusion import H_POS, DroneFilter, FusionParams
from scipy.linalg import solve_discrete_are


def test_one_cycle_by_hand() -> None:
    p = FusionParams(
        accel_noise=0.0,
        command_rel_sigma=0.15,
        vo_sigma_m=0.05,
        drift_sigma_mps=0.0,
        command_timing_sigma=0.0,
    )
    f = DroneFilter([1.0, 2.0, 1.0], 0.0, p, p0_sigma_m=0.1)
    u = np.array([0.4, 0.0, -0.3])  # |u| = 0.5 m → locomotion σ = 0.075 m
    f.predict(0.5, u)
    Pbar = 0.1**2 + 0.075**2  # P̄ = P + Q (eq. 1)
    assert f.position == pytest.approx([1.4, 2.0, 0.7])
    assert f.velocity == pytest.approx(u / 0.5)
    assert np.diag(f.position_cov) == pytest.approx([Pbar] * 3)
    z = np.array([1.5, 1.9, 0.7])
    f.update_vo(z)
    K = Pbar / (Pbar + 0.05**2)  # eq. 4
    assert f.position == pytest.approx(np.array([1.4, 2.0, 0.7]) + K * (z - [1.4, 2.0, 0.7]))  # eq. 5
    assert np.diag(f.position_cov) == pytest.approx([(1 - K) * Pbar] * 3)  # eq. 6


def test_steady_state_matches_riccati() -> None:
    p = FusionParams(accel_noise=0.3, vo_sigma_m=0.04, gate_sigmas=1e6, drift_sigma_mps=0.0)
    f = DroneFilter([0.0, 0.0, 1.0], 0.0, p, p0_sigma_m=1.0)
    dt = 1 / 30
    rng = np.random.default_rng(0)
    for _ in range(400):
        f.predict(dt)
        f.update_vo(rng.normal(0, 0.04, 3) + [0.0, 0.0, 1.0])
    f.predict(dt)  # compare the prior covariance
    F = np.eye(6)
    F[:3, 3:] = np.eye(3) * dt
    q = p.accel_noise
    Q = np.zeros((6, 6))
    Q[:3, :3] = np.eye(3) * dt**4 / 4 * q
    Q[:3, 3:] = Q[3:, :3] = np.eye(3) * dt**3 / 2 * q
    Q[3:, 3:] = np.eye(3) * dt**2 * q
    R = np.eye(3) * 0.04**2
    P_dare = solve_discrete_are(F.T, H_POS.T, Q, R)
    assert np.allclose(f.kf.P, P_dare, rtol=1e-4, atol=1e-10)


def test_yaw_wraps_across_pi() -> None:
    f = DroneFilter([0, 0, 1], math.pi - 0.05, FusionParams(vo_yaw_sigma_rad=0.01), yaw0_sigma_rad=0.01)
    f.predict(0.1, command_yaw_rad=0.0)
    f.update_vo(None, yaw_rad=-math.pi + 0.05)  # 0.1 rad further, across the wrap
    assert f.yaw == pytest.approx(math.pi + 0.0, abs=0.02)


def simulate(seed: int, vo_gap: tuple[int, int], rover_gap: tuple[int, int]) -> dict[str, float]:
    """1 m forward + 0.5 m left at 30 Hz; the command overshoots by 14 % (Table I's drone)."""
    rng = np.random.default_rng(seed)
    dt, n = 1 / 30, 180
    t = np.arange(n + 1) * dt
    s = 0.5 - 0.5 * np.cos(np.pi * t / t[-1])  # smooth 0 → 1
    truth = np.stack([1.14 * s, 0.57 * s, np.full_like(s, 1.0)], axis=1)
    cmd = np.stack([1.0 * s, 0.5 * s, np.full_like(s, 1.0)], axis=1)
    f = DroneFilter(truth[0], 0.0, FusionParams(vo_sigma_m=0.02, lost_sigma_m=0.15))
    errs, raw, lost_seen = [], [], False
    for k in range(1, n + 1):
        f.predict(dt, cmd[k] - cmd[k - 1])
        vo = truth[k] + rng.normal(0, 0.02, 3) if not vo_gap[0] <= k < vo_gap[1] else None
        rov = truth[k] + rng.normal(0, 0.04, 3) if not rover_gap[0] <= k < rover_gap[1] else None
        f.update_rover(rov, depth_m=1.5)
        f.update_vo(vo)
        lost_seen |= f.lost
        errs.append(np.linalg.norm(f.position - truth[k]))
        raw.append(np.linalg.norm(cmd[k] - truth[k]))
    return {
        "fused_final": errs[-1],
        "fused_max": max(errs),
        "raw_final": raw[-1],
        "lost": float(lost_seen),
        "sigma_final": math.sqrt(max(np.linalg.eigvalsh(f.position_cov))),
    }


def test_flight_with_both_measurements() -> None:
    r = simulate(1, (0, 0), (0, 0))
    assert r["raw_final"] == pytest.approx(math.hypot(0.14, 0.07), rel=1e-6)
    assert r["fused_final"] < 0.03 and r["fused_max"] < 0.05 and not r["lost"]


def test_out_of_rover_view_uses_vo_alone() -> None:
    r = simulate(2, (0, 0), (40, 181))
    assert r["fused_final"] < 0.04 and not r["lost"]


def test_vo_lost_uses_rover_and_locomotion() -> None:
    r = simulate(3, (60, 181), (0, 0))
    assert r["fused_final"] < 0.06 and not r["lost"]


def test_both_missing_grows_until_lost() -> None:
    r = simulate(4, (30, 181), (30, 181))
    # σ after D metres of commands alone ≈ 0.15 D (+ hover drift): D = 1.118 (1 − s(30)) m
    d = 1.118 * (1 - (0.5 - 0.5 * math.cos(math.pi * 30 / 180)))
    assert r["sigma_final"] == pytest.approx(math.hypot(0.15 * d, 0.03 * math.sqrt(5.0)), rel=0.1)
    assert r["lost"] == 1.0
