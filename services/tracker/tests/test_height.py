"""The drone's height reading above its take-off point (Tello ``h``): a measurement of z in the filter
and a gate on every PnP pose."""

from __future__ import annotations

import math

import numpy as np
from resight import geometry
from resight_tracker.core import DroneTracker, TrackerParams
from resight_tracker.fusion import DroneFilter
from resight_tracker.synthetic import PlaneScene
from resight_tracker.vo import DroneVO, VoParams

W, H = 480, 360
K = geometry.K_of(geometry.intrinsics_from_hfov(W, H, math.radians(82.6)))


def test_the_height_reading_measures_z_and_a_far_one_is_gated() -> None:
    f = DroneFilter([0.0, 0.0, 1.0], 0.0, p0_sigma_m=0.10)
    assert f.update_height(1.06)
    # σ_z 10 cm prior, σ 2 cm reading: the estimate moves 0.1²/(0.1² + 0.02²) of the way
    assert abs(f.position[2] - (1.0 + 0.06 * 0.01 / (0.01 + 0.0004))) < 1e-9
    assert math.sqrt(f.position_cov[2, 2]) < 0.02
    assert f.position[0] == 0.0 and f.position[1] == 0.0  # no correlation yet: x, y untouched
    rejected = f.rejected
    assert not f.update_height(1.5)  # 45 cm off a 2 cm-σ estimate: not this drone's height
    assert f.rejected == rejected + 1


def test_a_pnp_pose_at_the_wrong_height_is_refused() -> None:
    scene = PlaneScene(seed=3)
    T0 = geometry.camera_from_body(geometry.body_pose(0.0, 0.0, 1.0, 0.0))
    T1 = geometry.camera_from_body(geometry.body_pose(0.05, 0.02, 1.03, 0.01))
    img0, d0 = scene.render(T0, K, W, H)
    img1, _ = scene.render(T1, K, W, H)
    results = {}
    for name, height in (("none", None), ("right", float(T1[2, 3]) + 0.01), ("wrong", float(T1[2, 3]) - 0.08)):
        vo = DroneVO(K, VoParams(height_gate_m=0.05), seed=0)  # the gate is off by default (live timing)
        vo.start(img0, T0, d0)
        res = vo.step(img1, T0, height_camera_m=height)
        results[name] = (res, vo.height_refusals)
    for name in ("none", "right"):
        res, refusals = results[name]
        assert res.T_world_camera is not None and refusals == 0
        assert float(np.linalg.norm(res.T_world_camera[:3, 3] - T1[:3, 3])) < 0.01
    res, refusals = results["wrong"]
    assert refusals == 1
    assert res.T_world_camera is None or res.rotation_only  # no position from a pose 8 cm off its height


def test_the_tracker_takes_its_height_from_the_seat_plus_the_reading() -> None:
    scene = PlaneScene(seed=2)
    Tb = geometry.body_pose(0.0, 0.0, 1.0, 0.0)
    img, depth = scene.render(geometry.camera_from_body(Tb), K, W, H)
    tr = DroneTracker(K)
    tr.handover(0.0, img, Tb, depth)
    assert tr.height_ref_m == 1.0
    tr.set_height(0.05, 0.30)  # 30 cm above the take-off point
    tr.t_s = 0.1
    assert tr._height_z() is not None and abs(tr._height_z() - 1.30) < 1e-9  # type: ignore[operator]
    tr.t_s = 0.5  # the reading is 0.45 s old: too old to say where the drone is
    assert tr._height_z() is None
    # a track taken over in flight (height reading unknown at the hand-over) has no take-off height
    tr2 = DroneTracker(K)
    tr2.handover(0.0, img, Tb, depth, height_m=math.nan)
    tr2.set_height(0.05, 0.30)
    tr2.t_s = 0.1
    assert tr2.height_ref_m is None and tr2._height_z() is None


def test_a_wrong_take_off_height_is_dropped_after_refusing_every_pose_for_two_seconds() -> None:
    scene = PlaneScene(seed=2)
    Tb = geometry.body_pose(0.0, 0.0, 1.0, 0.0)
    Tc = geometry.camera_from_body(Tb)
    img, depth = scene.render(Tc, K, W, H)
    tr = DroneTracker(K, params=TrackerParams(vo=VoParams(height_gate_m=0.05)))  # the gate is off by default
    tr.handover(0.0, img, Tb, depth, height_m=-0.12)  # a reading 12 cm off: every VO pose is refused
    assert tr.height_ref_m is not None and abs(tr.height_ref_m - 1.12) < 1e-9
    t = 0.0
    while t < 2.5 and tr.height_ref_m is not None:
        t += 1 / 15
        tr.set_height(t, 0.0)
        est = tr.on_drone_frame(t, img)
        assert not est.vo_used or tr.height_ref_m is None
    assert tr.height_dropped == 1 and tr.height_ref_m is None and 1.9 < t < 2.2
    est = tr.on_drone_frame(t + 1 / 15, img)  # without the reference VO measures the position again
    assert est.vo_used and abs(est.position_m[2] - 1.0) < 0.05
    # a landing forgets the take-off height (the next take-off is from somewhere else)
    tr2 = DroneTracker(K)
    tr2.handover(0.0, img, Tb, depth)
    tr2.landed()
    assert tr2.height_ref_m is None
