"""The map-anchored VO's association: NCC is gain/offset invariant and sub-pixel."""

from __future__ import annotations

import cv2
import numpy as np
from resight_tracker.vo import ncc_match


def test_ncc_match_recovers_subpixel_shift_under_gain_change() -> None:
    rng = np.random.default_rng(7)
    base = cv2.GaussianBlur(rng.uniform(0, 255, (240, 320)).astype(np.float32), (0, 0), 2.0)
    base = cv2.normalize(base, None, 0, 255, cv2.NORM_MINMAX)
    shift = np.array([3.4, -2.7])  # live = render moved by this many pixels
    M = np.float32([[1, 0, shift[0]], [0, 1, shift[1]]])
    live = cv2.warpAffine(base, M, (320, 240), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    render_u8 = np.clip(base, 0, 255).astype(np.uint8)
    live_u8 = np.clip(0.7 * live + 30, 0, 255).astype(np.uint8)  # another camera's gain and offset
    pts = np.stack(np.meshgrid(np.arange(40, 280, 30), np.arange(40, 200, 30)), axis=-1).reshape(-1, 2)
    pts = pts.astype(np.float32)
    uv, ok = ncc_match(render_u8, live_u8, pts, 7, 8, 0.8)
    assert ok.mean() > 0.8
    err = uv[ok] - (pts[ok] + shift)
    assert np.median(np.abs(err)) < 0.2
    assert np.max(np.abs(err)) < 0.6


def test_few_inliers_triggers_below_the_threshold_and_below_a_share_of_the_last_anchor() -> None:
    """Before any anchor the rule is ``anchor_below_inliers`` (60); after an anchor that left 40, PnP must
    fall under 0.75 · 40 = 30 before it asks for another (the 0.2 s period still does)."""
    from resight_tracker.vo import DroneVO, VoParams

    vo = DroneVO(np.diag([500.0, 500.0, 1.0]), VoParams(anchor_inlier_drop=0.75))  # off by default
    assert vo._few_inliers(59) and not vo._few_inliers(60)
    vo._anchor_inliers = 40
    assert not vo._few_inliers(30) and vo._few_inliers(29)
    vo._anchor_inliers = 200  # a rich anchor: the absolute threshold rules
    assert vo._few_inliers(59) and not vo._few_inliers(60)
    vo = DroneVO(np.diag([500.0, 500.0, 1.0]), VoParams(anchor_inlier_drop=1.0))
    vo._anchor_inliers = 40
    assert vo._few_inliers(39) and not vo._few_inliers(40)
    vo = DroneVO(np.diag([500.0, 500.0, 1.0]), VoParams())  # the default: below 60, whatever the last anchor left
    vo._anchor_inliers = 40
    assert vo._few_inliers(59) and not vo._few_inliers(60)


def test_anchors_that_agree_against_a_confident_estimate_re_anchor_it() -> None:
    """The estimate is 15 cm off but its σ says half a centimetre: each anchor alone is refused for its
    jump (5σ + 8 cm = 10.5 cm); the third that agrees on the same correction is taken, marked
    ``reanchored``, and the pose is the true one."""
    import math

    from resight import geometry
    from resight_tracker.synthetic import PlaneScene
    from resight_tracker.vo import DroneVO

    W, H = 480, 360
    K = geometry.K_of(geometry.intrinsics_from_hfov(W, H, math.radians(82.6)))
    scene = PlaneScene(seed=6)
    T_true = geometry.camera_from_body(geometry.body_pose(0.0, 0.0, 1.0, 0.0))
    T_wrong = geometry.camera_from_body(geometry.body_pose(0.0, 0.15, 1.0, 0.0))
    img, depth = scene.render(T_true, K, W, H)

    def rendered(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return scene.render(T, K, W, H)

    vo = DroneVO(K, seed=1)
    _, wrong_depth = scene.render(T_wrong, K, W, H)
    vo.start(img, T_wrong, wrong_depth)  # the hand-over itself was wrong: the tracks carry it
    vo.forget_3d()
    results = []
    for i in range(4):
        res = vo.step(img, T_wrong, render_provider=rendered, sigma_pred_m=0.005, t_s=0.25 * i)
        results.append(res)
        if res.reanchored:
            break
    assert [r.reanchored for r in results] == [False, False, True], [(r.anchored, r.reanchored) for r in results]
    got = results[-1]
    assert got.anchored and got.T_world_camera is not None
    assert float(np.linalg.norm(got.T_world_camera[:3, 3] - T_true[:3, 3])) < 0.01
    assert vo.n_reanchored == 1
