"""Missions back to back (issue 16, item 5): no reset between them, each pre-flight starts from wherever the
drone sits on the deck — the seat it was put on by hand, then where the last mission landed it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from resight import geometry, vehicles
from resight_evals.harness import LockstepMission, RunConfig
from resight_mission.machine import State, mission_config
from resight_mission.preflight import preflight

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def mapped() -> LockstepMission:
    m = LockstepMission(RunConfig(seed=0))
    m.build_map()
    return m


@pytest.mark.parametrize(
    ("where", "dx_m", "dy_m", "dyaw_deg"),
    [
        ("the deck centre", vehicles.DECK_CENTER_IN_BASE_M[0] - vehicles.SEAT_IN_BASE_M[0], 0.0, 0.0),
        ("10 cm behind the seat, turned", -0.10, 0.0, 3.0),
        ("10 cm off the seat sideways", -0.03, 0.10, 0.0),
    ],
)
def test_the_preflight_finds_the_drone_anywhere_on_the_deck(
    mapped: LockstepMission, where: str, dx_m: float, dy_m: float, dyaw_deg: float
) -> None:
    """Before any landing the nominal seat is the seat; the drone sits elsewhere on the deck. The pre-flight
    (the mission pipeline's own inputs: nominal seat, fallback seats, the deck's outline) recovers where."""
    m = mapped
    T_base_body = vehicles.T_base_seat() @ geometry.make_T(geometry.rot_z(math.radians(dyaw_deg)), (dx_m, dy_m, 0.0))
    m.sim.drone(m.drone_id).seat_on(m.sim.rover.name, T_base_body)
    m.sim.step(m.cfg.dt_s)
    m.mission.on_rover(m.rover.feedback())
    truth = m.sim.drone(m.drone_id).T_world_body
    m.mission.on_video(m.video_msg(full=True))
    inputs = m.mission.preflight_inputs()
    assert inputs is not None
    res = inputs.run(m.pmap)
    assert res.ok, f"{where}: {res.reason}"
    assert res.points_world.shape[0] >= 30
    err = float(np.linalg.norm(res.T_world_body[:2, 3] - truth[:2, 3]))
    yaw_err = abs(geometry.wrap_angle(geometry.yaw_of(res.T_world_body) - geometry.yaw_of(truth)))
    assert err < 0.02, f"{where}: seat error {err * 100:.1f} cm ({res.reason})"
    assert yaw_err < math.radians(1.5)


def test_a_nominal_seat_whose_scene_does_not_match_falls_back_to_the_seats_over_the_deck(
    mapped: LockstepMission,
) -> None:
    """A nominal seat whose generated scene shows something else (a touchdown remembered turned half
    round: the search's ±10° cannot reach it) gives too few matches or a winner that explains too few;
    the fallback seats over the deck find the drone."""
    m = mapped
    T_base_body = vehicles.T_base_seat() @ geometry.make_T(np.eye(3), (-0.08, 0.02, 0.0))
    m.sim.drone(m.drone_id).seat_on(m.sim.rover.name, T_base_body)
    m.sim.step(m.cfg.dt_s)
    m.mission.on_rover(m.rover.feedback())
    truth = m.sim.drone(m.drone_id).T_world_body
    wrong = truth @ geometry.make_T(geometry.rot_z(math.pi / 2), (0.0, 0.0, 0.0))
    res = preflight(
        m.drone_frame(m.drone_intr),
        m.pmap,
        wrong,
        m.T_bc,
        m.drone_intr,
        fallback_seats=m.mission.fallback_seats(),
        deck_edges=m.mission.deck_edges(),
    )
    assert res.ok and res.seat_index > 0 and res.seats_tried == 10, res.reason
    assert float(np.linalg.norm(res.T_world_body[:2, 3] - truth[:2, 3])) < 0.02, res.reason
    assert abs(geometry.wrap_angle(geometry.yaw_of(res.T_world_body) - geometry.yaw_of(truth))) < math.radians(1.5)


@pytest.mark.timeout(1200)  # three missions in lock-step: minutes on a loaded machine
def test_three_missions_back_to_back_all_land() -> None:
    """One world, one map, no reset: each mission's pre-flight from where the last one landed the drone."""
    m = LockstepMission(RunConfig(seed=1, profile="none", dt_s=1 / 10, rover_every=2, mission=mission_config("none")))
    for i in range(3):
        sits = m.sim.drone(m.drone_id).T_world_body[:3, 3].copy()
        r = m.run()
        story = f"mission {i + 1} (drone sat at {np.round(sits, 3)}): " + " → ".join(
            f"{s['to']} ({s['reason']})" for s in r.states
        )
        assert r.preflight is not None and r.preflight.ok, story
        assert r.preflight.points_world.shape[0] >= 30, story
        assert r.seat_error_m < 0.03, story
        assert r.states[-1]["to"] == State.LANDED and r.landed and not r.missed, story
        assert r.landing_error_m <= 0.15, story
    # after the first mission the drone never sat on the seat it was put on
    assert m.mission.touchdown_in_base is not None


def test_a_drone_off_the_deck_fails_the_preflight_instead_of_a_guess(mapped: LockstepMission) -> None:
    """A drone that landed in place on the floor behind the rover (ToF reads "landed" there too): no seat on
    the deck explains its image, and the pre-flight says so rather than hand over a pose it did not find."""
    m = mapped
    d = m.sim.drone(m.drone_id)
    d.place(-0.45, -0.05, 0.0, 0.05)
    m.sim.step(m.cfg.dt_s)
    m.mission.on_rover(m.rover.feedback())
    m.mission.on_video(m.video_msg(full=True))
    inputs = m.mission.preflight_inputs()
    assert inputs is not None
    res = inputs.run(m.pmap)
    assert not res.ok and res.seats_tried == 10, res.reason
