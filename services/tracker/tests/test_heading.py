"""The attitude sensor's yaw (DroneState.yaw_rad) as a heading prior on every VO pose: its offset to
the world comes from the seat's yaw, its σ grows with time and with the yaw rate, a jump of its
reference is re-based."""

from __future__ import annotations

import math

import numpy as np
from resight import geometry
from resight_tracker.core import DroneTracker
from resight_tracker.synthetic import PlaneScene
from resight_tracker.vo import camera_heading

W, H = 480, 360
K = geometry.K_of(geometry.intrinsics_from_hfov(W, H, math.radians(82.6)))


def _tracker(yaw_rad: float) -> DroneTracker:
    scene = PlaneScene(seed=4)
    Tb = geometry.body_pose(0.0, 0.0, 1.0, yaw_rad)
    img, depth = scene.render(geometry.camera_from_body(Tb), K, W, H)
    tr = DroneTracker(K)
    tr.set_heading(-0.1, math.radians(-37.0))  # before the hand-over: no tracker state to tie it to
    tr.handover(0.0, img, Tb, depth, yaw_sigma_rad=math.radians(0.3))
    return tr


def test_the_sensor_yaw_is_tied_to_the_seat_yaw_at_the_hand_over() -> None:
    tr = _tracker(math.radians(20.0))
    # the sensor said -37° on the seat, the rover's map says 20°: 57° apart from now on
    assert tr.heading_offset_rad is not None
    assert abs(math.degrees(tr.heading_offset_rad) - 57.0) < 1e-9
    tr.set_heading(0.1, math.radians(-36.0))  # turned 1° ccw
    got = tr._heading_body(0.12)
    assert got is not None
    yaw, sigma = got
    assert abs(math.degrees(yaw) - 21.0) < 1e-9
    # the seat's 0.3°, two readings' 0.5° each, the offset's random walk over 0.12 s; one degree in
    # 0.2 s is the integer readings' step, not a turn (no rate term)
    assert tr.heading_rate_radps == 0.0
    expect = math.sqrt(
        math.radians(0.3) ** 2 + 2 * math.radians(0.5) ** 2 + tr.params.heading_walk_rad_sqrt_s**2 * 0.12
    )
    assert abs(sigma - expect) < 1e-12


def test_the_prior_grows_with_time_and_with_the_turn_rate() -> None:
    tr = _tracker(0.0)
    tr.set_heading(0.1, math.radians(-37.0))
    _, s0 = tr._heading_body(0.1) or (0.0, math.inf)
    tr.set_heading(60.0, math.radians(-37.0))
    _, s60 = tr._heading_body(60.0) or (0.0, math.inf)
    walk = tr.params.heading_walk_rad_sqrt_s
    assert abs(s60**2 - s0**2 - walk**2 * 59.9) < 1e-12  # the offset's random walk, nothing fixed it
    # turning at 60°/s: 0.15 s of video lag is 9° — no prior then
    tr.set_heading(60.1, math.radians(-31.0))
    assert tr._heading_body(60.1) is None
    # stopped: the rate over 0.4 s is 0
    tr.set_heading(60.5, math.radians(-31.0))
    assert tr._heading_body(60.5) is not None
    # a reading older than half a second is not used
    assert tr._heading_body(61.1) is None


def test_a_step_of_the_sensor_reference_keeps_the_world_yaw() -> None:
    tr = _tracker(math.radians(5.0))
    tr.set_heading(0.1, math.radians(-37.0))
    before = tr._heading_body(0.1)
    assert before is not None
    tr.set_heading(0.2, 0.0)  # 37° in 0.1 s: no Tello turns that fast, the firmware zeroed its yaw
    assert tr.heading_rebases == 1
    got = tr._heading_body(0.2)
    assert got is not None  # not taken for a turn either: the rate is the drone's, not the step's
    assert abs(math.degrees(got[0] - before[0])) < 1e-9


def test_a_real_turn_the_estimate_missed_is_not_re_based_away() -> None:
    """The drone drifts round 13° while VO is lost; the sensor's yaw stays the truth and pulls the
    filter's yaw with it (it was re-based onto the wrong estimate before: 10° off for good)."""
    tr = _tracker(0.0)
    for i in range(1, 60):  # 6 s: 13° of slow turn, 2°/s
        t = 0.1 * i
        tr.set_heading(t, math.radians(-37.0 - 13.0 * min(1.0, t / 6.0)))
        tr._predict(t)  # a frame: the filter's prediction (no motion commanded)
        head = tr._heading_body(t)
        assert head is not None
        tr._apply_heading(head)
    assert tr.heading_rebases == 0
    assert abs(math.degrees(tr._f().yaw) + 12.8) < 0.5, math.degrees(tr._f().yaw)


def test_the_prior_reaches_the_vo() -> None:
    """On a frame the prior's heading is the camera's optical axis at the sensor's yaw."""
    scene = PlaneScene(seed=4)
    tr = _tracker(0.0)
    tr.set_heading(0.05, math.radians(-37.0 + 2.0))
    Tb = geometry.body_pose(0.0, 0.0, 1.0, math.radians(2.0))
    img, _ = scene.render(geometry.camera_from_body(Tb), K, W, H)
    est = tr.on_drone_frame(0.066, img)
    assert tr.vo.heading_camera is not None
    assert abs(math.degrees(tr.vo.heading_camera[0]) - 2.0) < 1e-6
    assert est.vo_used and est.vo is not None and est.vo.T_world_camera is not None
    assert abs(math.degrees(camera_heading(est.vo.T_world_camera)) - 2.0) < 0.3
    assert 0.5 < math.degrees(est.yaw_rad) < 2.0  # the filter moves toward the measured turn
    assert float(np.linalg.norm(est.position_m - Tb[:3, 3])) < 0.02
    assert abs(math.degrees(camera_heading(geometry.camera_from_body(Tb))) - 2.0) < 1e-9


def test_the_offset_follows_well_conditioned_poses_and_not_far_walls() -> None:
    """What a VO pose's pixels say of the heading moves the offset by how well they say it."""
    from resight_tracker.vo import VoResult

    tr = _tracker(0.0)
    tr.set_heading(0.1, math.radians(-37.0))
    off0 = tr.heading_offset_rad
    assert off0 is not None
    T = np.eye(4)
    # far walls: the pixels say 4° off with a σ of 5°: the offset hardly moves
    far = VoResult(T, False, 50, 40, 0.8, 0.01, heading_img=(math.radians(4.0), math.radians(5.0) ** 2))
    tr._fix_heading_offset(10.0, 0.0, far)
    moved_far = math.degrees((tr.heading_offset_rad or 0.0) - off0)
    assert 0.0 < moved_far < 0.15
    # texture close by: 1° off with a σ of 0.1°: the offset goes most of the way
    near = VoResult(T, False, 200, 150, 0.6, 0.004, True, heading_img=(math.radians(1.0), math.radians(0.1) ** 2))
    tr._fix_heading_offset(20.0, 0.0, near)
    moved = math.degrees((tr.heading_offset_rad or 0.0) - off0)
    assert 0.5 < moved < 1.0
    assert math.sqrt(tr.heading_offset_var) < math.radians(0.45)
    # a pose 20° off its prior is an outlier, not a measurement
    before = tr.heading_offset_rad
    wild = VoResult(T, False, 200, 150, 0.6, 0.004, True, heading_img=(math.radians(20.0), math.radians(0.1) ** 2))
    tr._fix_heading_offset(21.0, 0.0, wild)
    assert tr.heading_offset_rad == before
