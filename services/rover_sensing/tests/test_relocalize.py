"""Render-and-compare relocalization on the simulator's world with simulated drift."""

from __future__ import annotations

import math

import numpy as np
import pytest
from resight.geometry import body_pose, camera_from_body, intrinsics, make_T, rot_z
from resight.relocalize import Relocalizer, pose_delta
from resight.render import PointMap, View, render
from resight_rover_sensing.localize import RoverLocalizer, keyframe_due, planar
from resight_sim.rover import DepthParams, rgbd_noise
from resight_sim.world import World

INTR = intrinsics(320, 240, 231.0, 231.0, 159.5, 119.5)  # the rover camera's field of view at half size
T_BASE_CAMERA = camera_from_body(np.eye(4), (0.197, 0.0, 0.2205))


@pytest.fixture(scope="module")
def world_and_map() -> tuple[World, PointMap]:
    world = World.load(seed=0)
    rng = np.random.default_rng(3)
    m = PointMap(voxel_m=0.01)
    for x, yaw in ((0.0, 0.0), (0.6, 0.25), (0.6, -0.25)):
        T = body_pose(x, 0.0, 0.0, yaw) @ T_BASE_CAMERA
        rgb, d = world.render(T, INTR)
        rgb, d = rgbd_noise(rgb, d, rng, DepthParams())
        m.integrate(rgb, d, INTR, T, max_depth_m=5.0)
    return world, m


def _fn(m: PointMap):  # type: ignore[no-untyped-def]
    def f(T: np.ndarray) -> View:
        return render(m, T, INTR)

    return f


def test_drifted_pose_is_corrected(world_and_map: tuple[World, PointMap]) -> None:
    world, m = world_and_map
    rng = np.random.default_rng(0)
    reloc = Relocalizer()
    for x, yaw in ((0.3, 0.1), (1.0, -0.15)):
        T_true = body_pose(x, 0.05, 0.0, yaw) @ T_BASE_CAMERA
        rgb, _ = rgbd_noise(*world.render(T_true, INTR), rng, DepthParams())
        # odometry drift: 8 cm sideways/forward, 4 degrees of yaw
        T_claim = body_pose(x + 0.06, 0.05 - 0.05, 0.0, yaw + math.radians(4.0)) @ T_BASE_CAMERA
        r = reloc.relocalize(_fn(m), rgb, INTR, T_claim)
        e_m, e_rad = pose_delta(T_true, r.T_world_camera)
        assert r.accepted, r.reason
        assert e_m < 0.02 and math.degrees(e_rad) < 1.0, (e_m, math.degrees(e_rad))
        assert r.inliers >= 12 and r.jump_m > 0.05


def test_absurd_claim_is_refused(world_and_map: tuple[World, PointMap]) -> None:
    world, m = world_and_map
    T_true = body_pose(0.3, 0.0, 0.0, 0.0) @ T_BASE_CAMERA
    rgb, _ = world.render(T_true, INTR)
    T_claim = body_pose(0.3, 0.0, 0.0, math.radians(170.0)) @ T_BASE_CAMERA  # looking the other way
    r = Relocalizer().relocalize(_fn(m), rgb, INTR, T_claim)
    assert not r.accepted and r.reason
    np.testing.assert_array_equal(r.T_world_camera, T_claim)


def test_localizer_chains_odometry_and_corrects_planar(world_and_map: tuple[World, PointMap]) -> None:
    world, m = world_and_map
    loc = RoverLocalizer(T_BASE_CAMERA)
    odo0 = body_pose(0.0, 0.0, 0.0, 0.0)
    loc.on_odometry(odo0)
    # odometry claims 0.36 m and 4 degrees; truth is 0.30 m straight
    loc.on_odometry(make_T(rot_z(math.radians(4.0)), (0.36, 0.0, 0.0)))
    T_true = body_pose(0.3, 0.0, 0.0, 0.0)
    rgb, _ = world.render(T_true @ T_BASE_CAMERA, INTR)
    dec = loc.on_keyframe(_fn(m), rgb, INTR)
    assert dec.reloc is not None and dec.reloc.accepted and dec.fuse
    assert np.linalg.norm(dec.T_world_base[:2, 3] - T_true[:2, 3]) < 0.02
    assert dec.T_world_base[2, 3] == 0.0 and np.allclose(dec.T_world_base, planar(dec.T_world_base))
    # a later odometry increment applies on top of the correction, not on the raw odometry
    loc.on_odometry(make_T(rot_z(math.radians(4.0)), (0.46, 0.0, 0.0)))
    assert loc.T_world_base[0, 3] == pytest.approx(dec.T_world_base[0, 3] + 0.1, abs=0.01)
    assert keyframe_due(None, np.eye(4), 0.3, 0.2)
    assert not keyframe_due(np.eye(4), body_pose(0.2, 0, 0, 0.1), 0.3, 0.2)
    assert keyframe_due(np.eye(4), body_pose(0.0, 0, 0, 0.25), 0.3, 0.2)
