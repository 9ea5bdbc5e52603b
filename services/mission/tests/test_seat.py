"""Where the pre-flight looks for the drone on the deck: the touchdown of the last mission (rover base frame,
so it moves with the rover), the nominal seat before any landing, fallback seats spanning the deck, and the
part of the drone's image its own rover's deck hides (not in the rover's reconstruction, never matched)."""

from __future__ import annotations

import math

import numpy as np
from resight import geometry, vehicles
from resight.v1 import drone_pb2, rover_pb2, tracker_pb2
from resight_mission.machine import MissionConfig, State
from resight_mission.pipeline import MissionPipeline
from resight_mission.preflight import occluded

T_WORLD_BASE = geometry.body_pose(1.0, -0.5, 0.0, 0.6)


def rover(T: np.ndarray) -> rover_pb2.RoverPose:
    return rover_pb2.RoverPose(T_world_base=geometry.T_to_pose(T))


def pose_at(T_world_body: np.ndarray, lost: bool = False) -> tracker_pb2.TrackedPose:
    return tracker_pb2.TrackedPose(
        position_m=geometry.vec3(T_world_body[:3, 3]),
        yaw_rad=geometry.yaw_of(T_world_body),
        T_world_body=geometry.T_to_pose(T_world_body),
        lost=lost,
    )


def landed_pipeline() -> MissionPipeline:
    p = MissionPipeline(MissionConfig())
    p.on_rover(rover(T_WORLD_BASE))
    p.machine.state = State.LANDED
    return p


def test_before_any_landing_the_nominal_seat_is_the_seat() -> None:
    p = landed_pipeline()
    np.testing.assert_allclose(p.nominal_seat(), T_WORLD_BASE @ vehicles.T_base_seat(), atol=1e-12)


def test_the_touchdown_is_the_next_nominal_seat_and_moves_with_the_rover() -> None:
    p = landed_pipeline()
    # the tracker's pose at touchdown: 3 cm behind and 2 cm left of the deck centre, turned 4°, 1 cm high
    T_base_body = geometry.body_pose(
        vehicles.DECK_CENTER_IN_BASE_M[0] - 0.03, 0.02, vehicles.SEAT_IN_BASE_M[2] + 0.01, math.radians(4.0)
    )
    p.on_pose(pose_at(T_WORLD_BASE @ T_base_body), 1.0)
    on_deck = geometry.body_pose(vehicles.DECK_CENTER_IN_BASE_M[0] - 0.03, 0.02, vehicles.SEAT_IN_BASE_M[2], 0.07)
    on_deck[:3, :3] = geometry.rot_z(math.radians(4.0))  # level, at the seat's height
    np.testing.assert_allclose(p.nominal_seat(), T_WORLD_BASE @ on_deck, atol=1e-9)
    # the rover drives on: the drone rides on its deck
    T_moved = geometry.body_pose(2.0, 0.5, 0.0, -0.3)
    p.on_rover(rover(T_moved))
    np.testing.assert_allclose(p.nominal_seat(), T_moved @ on_deck, atol=1e-9)
    # a lost pose changes nothing; once the drone flies, where it sat is forgotten
    p.on_pose(pose_at(T_moved @ geometry.body_pose(0.5, 0.0, 0.3, 0.0), lost=True), 2.0)
    np.testing.assert_allclose(p.nominal_seat(), T_moved @ on_deck, atol=1e-9)
    # a landing's last states still say "flying" (they may come after its last pose): kept
    p.on_state(drone_pb2.DroneState(flying=True), 2.5)
    p.machine.state = State.PREFLIGHT
    p.on_state(drone_pb2.DroneState(flying=True), 2.6)
    np.testing.assert_allclose(p.nominal_seat(), T_moved @ on_deck, atol=1e-9)
    p.machine.state = State.TAKEOFF
    p.on_state(drone_pb2.DroneState(flying=True), 3.0)
    np.testing.assert_allclose(p.nominal_seat(), T_moved @ vehicles.T_base_seat(), atol=1e-12)


def test_a_touchdown_off_the_deck_or_outside_a_landing_is_not_a_seat() -> None:
    p = landed_pipeline()
    p.on_pose(pose_at(T_WORLD_BASE @ geometry.body_pose(0.6, 0.3, 0.02, 0.0)), 1.0)  # landed in place
    np.testing.assert_allclose(p.nominal_seat(), T_WORLD_BASE @ vehicles.T_base_seat(), atol=1e-12)
    q = MissionPipeline(MissionConfig())
    q.on_rover(rover(T_WORLD_BASE))
    q.machine.state = State.EXPLORE  # a pose in flight is not a touchdown
    q.on_pose(pose_at(T_WORLD_BASE @ vehicles.T_base_deck()), 1.0)
    assert q.touchdown_in_base is None


def test_fallback_seats_span_the_deck_the_seat_and_its_centre() -> None:
    p = landed_pipeline()
    seats = p.fallback_seats()
    in_base = np.array([(geometry.inv_T(T_WORLD_BASE) @ T)[:3, 3] for T in seats])
    deck = np.array(vehicles.DECK_CENTER_IN_BASE_M)
    # the nominal (the seat) is not tried twice; the deck centre is, and the ring round it at 6 cm
    assert not np.any(np.linalg.norm(in_base[:, :2] - np.array(vehicles.SEAT_IN_BASE_M[:2]), axis=1) < 0.01)
    assert np.any(np.linalg.norm(in_base[:, :2] - deck[:2], axis=1) < 1e-9)
    assert len(seats) == 9
    np.testing.assert_allclose(in_base[:, 2], vehicles.SEAT_IN_BASE_M[2])
    assert np.all(np.abs(in_base[:, :2] - deck[:2]) <= 0.06 + 1e-9)
    # once the drone landed at the deck centre, the seat is among the fallbacks
    p.on_pose(pose_at(T_WORLD_BASE @ vehicles.T_base_deck()), 1.0)
    again = np.array([(geometry.inv_T(T_WORLD_BASE) @ T)[:3, 3] for T in p.fallback_seats()])
    assert np.any(np.linalg.norm(again[:, :2] - np.array(vehicles.SEAT_IN_BASE_M[:2]), axis=1) < 1e-9)


def test_the_deck_hides_the_image_below_its_front_guard() -> None:
    """From the deck centre the front guard's top edge is D ahead of the drone's camera and h below it:
    every pixel below row cy + fy·h/D is the deck (closed form, the camera level and facing forward)."""
    p = landed_pipeline()
    intr = geometry.intrinsics(960, 720, 700.0, 700.0, 479.5, 359.5)
    K = geometry.K_of(intr)
    T_base_body = geometry.body_pose(vehicles.DECK_CENTER_IN_BASE_M[0], 0.0, vehicles.SEAT_IN_BASE_M[2], 0.0)
    T_wc = T_WORLD_BASE @ T_base_body @ vehicles.T_body_camera()
    hidden = occluded(p.deck_edges(), K, T_wc, 960, 720)
    cam = T_base_body @ vehicles.T_body_camera()
    D = vehicles.DECK_CENTER_IN_BASE_M[0] + vehicles.DECK_SIZE_M / 2 - cam[0, 3]
    h = cam[2, 3] - (vehicles.DECK_TOP_M + vehicles.GUARD_HEIGHT_M)
    row = 359.5 + 700.0 * h / D
    first = int(np.argmax(hidden[:, 480]))
    assert abs(first - row) <= 1.0
    assert hidden[first:, :].all() and not hidden[: first - 1, :].any()
    # from the seat, right behind the rover's camera, the guard is under the camera: nothing hidden
    T_seat_wc = T_WORLD_BASE @ vehicles.T_base_seat() @ vehicles.T_body_camera()
    assert not occluded(p.deck_edges(), K, T_seat_wc, 960, 720).any()
