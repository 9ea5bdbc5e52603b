"""The tracker re-seats a confidently wrong estimate on the rover's detection (VO fault), and only
when the rover's detections agree with each other."""

from __future__ import annotations

import math

import numpy as np
from resight import geometry
from resight_tracker.core import DroneTracker
from resight_tracker.synthetic import PlaneScene

W, H = 480, 360
K = geometry.K_of(geometry.intrinsics_from_hfov(W, H, math.radians(82.6)))


def seated_tracker() -> DroneTracker:
    scene = PlaneScene(seed=2)
    Tb = geometry.body_pose(0.0, 0.0, 1.0, 0.0)
    img, depth = scene.render(geometry.camera_from_body(Tb), K, W, H)
    tr = DroneTracker(K)
    assert tr.handover(0.0, img, Tb, depth) > 100
    return tr


def test_three_agreeing_far_detections_reseat_the_estimate() -> None:
    tr = seated_tracker()
    assert tr.filter is not None
    wrong = tr.filter.position  # VO keeps saying the drone is here (σ 5 mm) ...
    truth = np.array([0.18, -0.10, 1.05])  # ... while it is 21 cm away
    rng = np.random.default_rng(4)
    for i in range(2):
        for _ in range(3):  # VO at 15 Hz, the rover at 5 Hz
            tr.filter.update_vo(wrong, None, sigma_m=0.005)
        est = tr.on_rover_detection(0.2 * (i + 1), truth + rng.normal(0, 0.005, 3), depth_m=1.3)
        assert tr.reseats == 0
    assert float(np.linalg.norm(est.position_m - truth)) > 0.15  # the confident VO outweighs the rover
    est = tr.on_rover_detection(0.6, truth + rng.normal(0, 0.005, 3), depth_m=1.3)
    assert tr.reseats == 1 and est.rover_used
    assert float(np.linalg.norm(est.position_m - truth)) < 0.015
    # the VO forgot its 3-D tracks (they came through the wrong pose) and anchors next
    assert not np.isfinite(tr.vo.X[:, 0]).any()
    assert math.sqrt(float(np.max(np.diag(est.covariance)))) < 0.05


def test_scattered_or_isolated_far_detections_do_not_reseat() -> None:
    tr = seated_tracker()
    p0 = tr.filter.position if tr.filter is not None else np.zeros(3)
    # far, but jumping about by 40 cm between detections: not one drone seen consistently
    for i, off in enumerate(([0.3, 0, 0], [-0.2, 0.3, 0], [0.1, -0.3, 0.1], [-0.3, -0.1, 0])):
        tr.on_rover_detection(0.2 * (i + 1), p0 + np.asarray(off), depth_m=1.3)
    assert tr.reseats == 0
    # far once, then near: the run of disagreements is broken
    tr2 = seated_tracker()
    q0 = tr2.filter.position if tr2.filter is not None else np.zeros(3)
    for i, off in enumerate(([0.2, 0, 0], [0.2, 0, 0], [0.0, 0, 0], [0.2, 0, 0], [0.2, 0, 0])):
        tr2.on_rover_detection(0.2 * (i + 1), q0 + np.asarray(off), depth_m=1.3)
    assert tr2.reseats == 0
