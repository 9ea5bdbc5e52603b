"""The rover-side detector on simulated rover frames (lock-step simulator, seeded): the drone in
front of the rover is found and placed by eq. 5 within a few cm; frames without it give nothing."""

from __future__ import annotations

import pytest
from resight_evals.detection import evaluate


@pytest.mark.slow
def test_detects_drone_in_sim_frames() -> None:
    st = evaluate(
        seed=3,
        distances_m=(1.0, 2.2),
        heights_m=(0.5,),
        laterals_m=(0.0, 0.3),
        frames_per_spot=2,
        negatives=4,
    )
    s = st.summary()
    assert st.positives == 8 and st.out_of_view == 0
    assert s["recall"] >= 0.85
    assert s["precision"] == 1.0
    assert st.neg_detections == 0
    # eq. 5 with the nearest-surface → centre compensation: a few cm, no gross depth bias
    assert s["position_error_m"]["p90"] < 0.06
    assert abs(s["depth_bias_m"]) < 0.035


def _driving_detections(still_frames: int) -> tuple[int, float | None]:
    """The rover drives 0.3 m at 0.15 m/s past a hovering drone, its frames stamped with a pose two
    frames old (odometry lags the camera), then stops; the drone moves 20 cm. (false detections while
    driving, the error of the detection after the move)."""
    import dataclasses

    import numpy as np
    from resight import geometry, vehicles
    from resight_sim.lockstep import SimConfig, Simulation
    from resight_tracker.detect import DetectParams, DroneDetector

    sim = Simulation(SimConfig(seed=4, drones=1))
    params = dataclasses.replace(DetectParams(), still_frames=still_frames)
    det = DroneDetector(geometry.K_of(sim.rover_intrinsics), params)
    drone = sim.drone("0")
    x0 = float(vehicles.ROVER_CAMERA_IN_BASE_M[0]) + 1.8
    dt = 1.0 / 15.0
    poses: list[np.ndarray] = []

    def frame() -> tuple[object, np.ndarray]:
        rgb, depth, T = sim.rover_rgbd()
        poses.append(T)
        return det.detect(rgb, depth, poses[max(0, len(poses) - 3)]), drone.T_world_body[:3, 3]

    frame()  # the background, before the drone is there
    drone.place(x0, 0.1, 0.6 - vehicles.DRONE_HALF_H_M, 0.3)
    sim._sync_world()  # noqa: SLF001 (a static scene: no time step wanted)
    false = 0
    sim.rover.set_twist(0.15, 0.0)
    for _ in range(30):  # 2 s of driving
        sim.rover.set_twist(0.15, 0.0)
        sim.step(dt)
        d, truth = frame()
        false += int(d is not None and float(np.linalg.norm(d.position_world_m - truth)) > 0.15)
    sim.rover.set_twist(0.0, 0.0)
    for _ in range(12):  # stopped: the background is the still view, with the drone in it
        sim.step(dt)
        frame()
    drone.place(x0 - 0.3, -0.1, 0.6 - vehicles.DRONE_HALF_H_M, 0.3)
    sim._sync_world()  # noqa: SLF001
    d, truth = frame()
    return false, None if d is None else float(np.linalg.norm(d.position_world_m - truth))


@pytest.mark.slow
def test_a_driving_rover_detects_nothing_false_and_finds_the_drone_once_stopped() -> None:
    # without the stillness rule the lagging pose makes floor and edges light up while driving
    false_any, _ = _driving_detections(still_frames=0)
    assert false_any >= 3
    false, err = _driving_detections(still_frames=8)
    assert false == 0
    assert err is not None and err < 0.08
