"""VO on exact synthetic projections with known motion (analytic textured planes)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from resight import geometry
from resight_tracker.synthetic import PlaneScene
from resight_tracker.vo import DroneVO, project, rotation_from_bearings

W, H = 960, 720
K = geometry.K_of(geometry.intrinsics_from_hfov(W, H, math.radians(82.6)))


def fly(scene: PlaneScene, poses: list[np.ndarray], pred_noise: float, seed: int) -> tuple[DroneVO, list]:
    rng = np.random.default_rng(seed)
    vo = DroneVO(K, seed=seed)
    T0 = geometry.camera_from_body(poses[0])
    img, depth = scene.render(T0, K, W, H)
    n3d = vo.start(img, T0, depth)
    assert n3d > 150
    out = []
    for Tb in poses[1:]:
        Tc = geometry.camera_from_body(Tb)
        img, _ = scene.render(Tc, K, W, H)
        # the commanded motion's prediction, off by a few cm / a degree (locomotion-model error)
        Tpred = Tc.copy()
        Tpred[:3, 3] += rng.normal(0, pred_noise, 3)
        Tpred[:3, :3] = geometry.rot_z(rng.normal(0, 0.01)) @ Tpred[:3, :3]
        out.append((Tc, vo.step(img, Tpred)))
    return vo, out


@pytest.mark.parametrize(
    ("name", "delta"),
    [
        ("forward", (0.8, 0.0, 0.0, 0.0)),
        ("left", (0.0, 0.6, 0.0, 0.0)),
        ("up", (0.0, 0.0, 0.4, 0.0)),
        ("yaw", (0.0, 0.0, 0.0, math.radians(20))),
    ],
)
def test_vo_recovers_known_motion(name: str, delta: tuple[float, float, float, float]) -> None:
    scene = PlaneScene(seed=3)
    steps = 12
    poses = [
        geometry.body_pose(delta[0] * i / steps, delta[1] * i / steps, 1.0 + delta[2] * i / steps, delta[3] * i / steps)
        for i in range(steps + 1)
    ]
    _vo, out = fly(scene, poses, pred_noise=0.03, seed=1)
    Tc, res = out[-1]
    assert res.T_world_camera is not None and not res.rotation_only
    err = np.linalg.norm(res.T_world_camera[:3, 3] - Tc[:3, 3])
    assert err < 0.02, f"{name}: position error {err:.3f} m"
    Tb_est = res.T_world_camera @ geometry.inv_T(geometry.camera_from_body(np.eye(4)))
    dyaw = geometry.wrap_angle(geometry.yaw_of(Tb_est) - delta[3])
    assert abs(dyaw) < math.radians(0.5)
    assert res.n_inliers > 50 and res.rms_px < 1.0


def test_pure_rotation_from_bearings() -> None:
    rng = np.random.default_rng(7)
    b1 = rng.normal(size=(80, 3))
    b1 /= np.linalg.norm(b1, axis=1, keepdims=True)
    R = geometry.rpy_to_R(0.02, -0.01, 0.3)
    b2 = b1 @ R.T
    b2[:10] = rng.normal(size=(10, 3))  # outliers
    b2 /= np.linalg.norm(b2, axis=1, keepdims=True)
    R_est, inl = rotation_from_bearings(b1, b2, rng)
    assert R_est is not None
    assert np.allclose(R_est, R, atol=1e-6)
    assert inl[10:].all() and not inl[:10].any()


def test_projection_roundtrip() -> None:
    T = geometry.camera_from_body(geometry.body_pose(0.2, -0.1, 1.1, 0.3))
    X = np.array([[3.0, 0.2, 1.0], [3.0, -0.5, 0.4]])
    uv, z = project(X, K, T)
    assert (z > 0).all()
    from resight_tracker.vo import backproject

    depth = np.zeros((H, W), np.float32)
    for (u, v), zz in zip(uv, z, strict=True):
        depth[int(round(v)), int(round(u))] = zz
    Xb = backproject(np.round(uv).astype(np.float32), depth, K, T)
    assert np.allclose(Xb, X, atol=0.01)


def test_tilt_prior_removes_the_pitch_height_ambiguity_of_a_planar_view() -> None:
    """A small fronto-parallel patch leaves pitch and height nearly interchangeable for PnP; the
    attitude sensor's tilt as a prior pins the height (the yaw / sideways valley stays, yaw is VO's)."""
    from resight_tracker.vo import DOWN_WORLD, refine_with_tilt

    Ks = geometry.K_of(geometry.intrinsics_from_hfov(480, 360, math.radians(82.6)))
    free_dz, tilt_dz = [], []
    for seed in range(6):
        rng = np.random.default_rng(seed)
        Tc = geometry.camera_from_body(geometry.body_pose(0.0, 0.0, 0.8, 0.0, math.radians(2.0), 0.0))
        X = np.c_[np.full(30, 1.5), rng.uniform(-0.25, 0.25, 30), 0.8 + rng.uniform(-0.25, 0.25, 30)]
        uv, _ = project(X, Ks, Tc)
        uv = uv + rng.normal(0.0, 0.7, uv.shape)
        T_cw = geometry.inv_T(Tc)
        r0, _ = cv2.Rodrigues(T_cw[:3, :3])
        ok, rv, tv = cv2.solvePnP(X, uv, Ks, None, r0.copy(), T_cw[:3, 3].reshape(3, 1).copy(), useExtrinsicGuess=True)
        assert ok
        R, _ = cv2.Rodrigues(rv)
        T_free = geometry.inv_T(geometry.make_T(R, tv.ravel()))
        g_prior = Tc[:3, :3].T @ DOWN_WORLD
        T_tilt = refine_with_tilt(X, uv, Ks, T_free, g_prior, 1.0, math.radians(1.0))
        free_dz.append(abs(T_free[2, 3] - Tc[2, 3]))
        tilt_dz.append(abs(T_tilt[2, 3] - Tc[2, 3]))
        # the refined pose's gravity agrees with the prior within its σ (1°)
        g = T_tilt[:3, :3].T @ DOWN_WORLD
        assert math.degrees(math.acos(min(1.0, float(g @ g_prior)))) < 1.0
        # and it still explains the pixels
        proj, _ = project(X, Ks, T_tilt)
        assert float(np.sqrt(np.mean(np.sum((proj - uv) ** 2, axis=1)))) < 1.5
    assert max(tilt_dz) < 0.01, tilt_dz
    assert np.mean(free_dz) > 3 * np.mean(tilt_dz), (free_dz, tilt_dz)


def test_heading_prior_removes_the_yaw_sideways_ambiguity_of_far_walls() -> None:
    """Far features at about one depth (the walls seen from over the deck) leave a sideways shift
    and a turn nearly interchangeable for PnP (25 cm at 3 m is 5°); the attitude sensor's yaw as a
    prior pins the sideways position, and the pose still explains the pixels."""
    from resight_tracker.vo import DOWN_WORLD, camera_heading, refine_with_tilt

    Ks = geometry.K_of(geometry.intrinsics_from_hfov(480, 360, math.radians(82.6)))
    free_dy, head_dy, free_dyaw = [], [], []
    for seed in range(8):
        rng = np.random.default_rng(seed)
        Tc = geometry.camera_from_body(geometry.body_pose(0.0, 0.0, 0.8, 0.0, math.radians(2.0), 0.0))
        # a band of wall 3 m ahead, 0.5 m wide: the view over the deck, few features and far
        X = np.c_[3.0 + rng.uniform(-0.1, 0.1, 20), rng.uniform(-0.25, 0.25, 20), 0.8 + rng.uniform(-0.3, 0.3, 20)]
        uv, _ = project(X, Ks, Tc)
        uv = uv + rng.normal(0.0, 0.8, uv.shape)
        T_cw = geometry.inv_T(Tc)
        r0, _ = cv2.Rodrigues(T_cw[:3, :3])
        ok, rv, tv = cv2.solvePnP(X, uv, Ks, None, r0.copy(), T_cw[:3, 3].reshape(3, 1).copy(), useExtrinsicGuess=True)
        assert ok
        R, _ = cv2.Rodrigues(rv)
        T_free = geometry.inv_T(geometry.make_T(R, tv.ravel()))
        g_prior = Tc[:3, :3].T @ DOWN_WORLD
        T_tilt = refine_with_tilt(X, uv, Ks, T_free, g_prior, 1.0, math.radians(1.0))
        # the yaw sensor: the true heading with 0.4° of error, σ 0.5°
        psi = camera_heading(Tc) + math.radians(float(rng.normal(0.0, 0.4)))
        T_head = refine_with_tilt(X, uv, Ks, T_free, g_prior, 1.0, math.radians(1.0), (psi, math.radians(0.5)))
        free_dy.append(abs(T_tilt[1, 3] - Tc[1, 3]))
        head_dy.append(abs(T_head[1, 3] - Tc[1, 3]))
        free_dyaw.append(abs(math.degrees(camera_heading(T_tilt) - camera_heading(Tc))))
        assert abs(math.degrees(camera_heading(T_head) - psi)) < 0.5
        proj, _ = project(X, Ks, T_head)
        assert float(np.sqrt(np.mean(np.sum((proj - uv) ** 2, axis=1)))) < 1.5
    # without the prior the valley shows: centimetres sideways and a fraction of a degree or more
    assert np.mean(free_dy) > 0.03 and np.mean(free_dyaw) > 0.5, (free_dy, free_dyaw)
    assert max(head_dy) < 0.05 and np.mean(head_dy) < np.mean(free_dy) / 2.5, (free_dy, head_dy)


def test_vo_recovers_after_every_track_was_lost() -> None:
    """A blinded stretch (black frames) loses every track; the next real frame is anchored on the
    rendered map at the prediction instead of staying lost forever."""
    Ws, Hs = 480, 360
    Ks = geometry.K_of(geometry.intrinsics_from_hfov(Ws, Hs, math.radians(82.6)))
    scene = PlaneScene(seed=5)
    T0 = geometry.camera_from_body(geometry.body_pose(0.0, 0.0, 1.0, 0.0))
    vo = DroneVO(Ks, seed=2)
    img, depth = scene.render(T0, Ks, Ws, Hs)
    assert vo.start(img, T0, depth) > 100

    def rendered(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return scene.render(T, Ks, Ws, Hs)

    black = np.zeros_like(img)
    for _ in range(3):
        res = vo.step(black, T0, render_provider=rendered, sigma_pred_m=0.05)
    assert res.T_world_camera is None
    T1 = geometry.camera_from_body(geometry.body_pose(0.05, 0.02, 1.03, 0.01))  # drifted while blind
    img1, _ = scene.render(T1, Ks, Ws, Hs)
    res = vo.step(img1, T0, render_provider=rendered, sigma_pred_m=0.05)
    assert res.T_world_camera is not None and res.anchored
    assert float(np.linalg.norm(res.T_world_camera[:3, 3] - T1[:3, 3])) < 0.01
    assert res.n_inliers >= 30
