"""Spare drones wait at their waiting places (issue 14): drone "1" on the floor beside the rover, facing the
way it does, where the pre-flight from the floor sees the mapped room (resight.vehicles.wait_place; the
mission service's default waiting place and the lock-step harness's are the same); drone "0" on the seat.
Each drone has its own Tello address (127.0.0.(1+i)) and its own random streams."""

from __future__ import annotations

import math

import numpy as np
import pytest
from resight import geometry, vehicles
from resight_sim.lockstep import SimConfig, Simulation
from resight_sim.service import drone_host


@pytest.mark.parametrize("rover_start", [(0.0, 0.0, 0.0), (0.5, -0.2, math.pi / 2)])
def test_a_spare_drone_waits_at_its_waiting_place_in_the_rovers_start_frame(
    rover_start: tuple[float, float, float],
) -> None:
    sim = Simulation(SimConfig(seed=3, drones=3, rover_start=rover_start, renderer="raycast"))
    x, y, yaw = rover_start
    T_start = geometry.body_pose(x, y, 0.0, yaw)
    for did in ("1", "2"):
        wx, wy, wyaw = vehicles.wait_place(did) or (math.nan, math.nan, math.nan)
        want = T_start @ geometry.body_pose(wx, wy, 0.0, wyaw)
        T = sim.drone(did).T_world_body
        np.testing.assert_allclose(T[:2, 3], want[:2, 3], atol=1e-9)
        assert T[2, 3] == pytest.approx(vehicles.DRONE_HALF_H_M, abs=1e-3)  # on the floor
        assert geometry.yaw_of(T) == pytest.approx(geometry.yaw_of(want), abs=1e-9)
    # drone 0 on the deck's seat
    seat = sim.rover.T_world_base @ vehicles.T_base_seat()
    np.testing.assert_allclose(sim.drone("0").T_world_body[:3, 3], seat[:3, 3], atol=1e-6)
    assert [drone_host("127.0.0.1", i) for i in range(3)] == ["127.0.0.1", "127.0.0.2", "127.0.0.3"]
