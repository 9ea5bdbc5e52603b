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


def test_agreeing_detections_below_the_range_finder_are_refused_and_a_floor_estimate_is_lifted() -> None:
    # the recorded failure: a driving rover saw a sliver of floor three times in a row at z ≈ 0 while
    # the drone flew at 1.45 m (the ToF said so); the tracker re-seated on the floor and the mission
    # climbed after a drone that was already high
    tr = seated_tracker()
    assert tr.filter is not None
    floor = np.array([1.69, 0.29, -0.01])
    for i in range(4):
        tr.set_range(0.2 * (i + 1), 1.45)
        tr.on_rover_detection(0.2 * (i + 1), floor, depth_m=1.0)
    assert tr.reseats == 0 and tr.detections_below_range == 4
    # without the range finder the same detections re-seat it
    tr2 = seated_tracker()
    for i in range(3):
        tr2.on_rover_detection(0.2 * (i + 1), floor, depth_m=1.0)
    assert tr2.reseats == 1 and tr2.filter is not None and abs(tr2.filter.position[2] - floor[2]) < 0.02
    # the range finder lifts the floor estimate to the bound and says it is unsure about the rest
    tr2.set_range(0.8, 1.45)
    est = tr2.on_rover_detection(0.8, np.array([1.0, 0.0, 1.45]), depth_m=2.0)  # far from both: gated
    assert tr2.range_fixes == 1
    assert abs(est.position_m[2] - 1.45) < 0.05
    assert math.sqrt(float(est.covariance[0, 0])) > 1.0  # x is suspect now: σ of the gap
    # a level bound: tilted 20°, a 1.45 m reading means 1.36 m of height at least
    tr3 = seated_tracker()
    tr3.set_attitude(math.radians(20.0), 0.0)
    tr3.set_range(0.2, 1.45)
    assert abs(tr3.range_m - 1.45 * math.cos(math.radians(20.0))) < 1e-9
    # the Tello's "no echo" value and NaN bound nothing
    tr3.set_range(0.4, 0.1)
    assert math.isnan(tr3.range_m)
