"""A drone scene is registered against the map before it paints it: an estimate centimetres off
would put the scene's colours beside their surfels."""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt
from resight.geometry import T_to_pose, body_pose, camera_from_body, image_msg, intrinsics
from resight.render import render
from resight.v1 import common_pb2, map_pb2
from resight_map_store.mapping import MapBuilder, decode_keyframe

W, H = 320, 240
INTR = intrinsics(W, H, 260.0, 260.0, 159.5, 119.5)
T_ROVER = camera_from_body(body_pose(0.0, 0.0, 0.5, 0.0))


def _texture(seed: int) -> npt.NDArray[np.uint8]:
    rng = np.random.default_rng(seed)
    g = cv2.GaussianBlur(rng.uniform(0, 255, (H, W)).astype(np.float32), (0, 0), 2.5)
    g = cv2.normalize(g, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return np.stack([g, 255 - g, g // 2 + 60], axis=-1)


def _keyframe(kid: str, rgb: npt.NDArray[np.uint8], T: npt.NDArray[np.float64], drone: bool) -> map_pb2.MapKeyframe:
    kf = map_pb2.MapKeyframe(
        header=common_pb2.Header(stamp_ns=1, frame_id="world"),
        keyframe_id=kid,
        vehicle_id="drone/0" if drone else "rover/0",
        source=map_pb2.MapKeyframe.SOURCE_DRONE if drone else map_pb2.MapKeyframe.SOURCE_ROVER,
        T_world_camera=T_to_pose(T),
        intrinsics=INTR,
        color=image_msg(rgb, "rgb8"),
        depth_scale=1000.0,
    )
    if not drone:
        kf.depth.CopyFrom(image_msg(np.full((H, W), 2000, np.uint16), "16UC1"))  # a wall 2 m ahead
    return kf


def _painted_error(register: bool) -> tuple[MapBuilder, float]:
    """The map after a drone scene taken at the truth but claimed 6 cm to the side: the mean colour
    error of the surfels against the rover's texture (the scene shows the same wall)."""
    b = MapBuilder(voxel_m=0.01, register_drone=register)
    b.add(decode_keyframe(_keyframe("rover", _texture(3), T_ROVER, drone=False)))
    before = b.map.colors.astype(np.float64).copy()
    T_true = camera_from_body(body_pose(0.3, 0.1, 0.6, 0.05))
    scene = render(b.map, T_true, INTR).color
    T_claimed = camera_from_body(body_pose(0.3, 0.16, 0.6, 0.05))  # the drone's estimate: 6 cm off
    b.add(decode_keyframe(_keyframe("drone", scene, T_claimed, drone=True)))
    n = len(before)
    err = float(np.mean(np.abs(b.map.colors[:n].astype(np.float64) - before)))
    return b, err


def test_a_drone_scene_claimed_6_cm_off_is_registered_and_paints_its_own_surfels() -> None:
    b, err = _painted_error(register=True)
    assert b.drone_registered == 1 and b.drone_unregistered == 0
    res = b.last_registration
    assert res is not None and res.accepted
    assert abs(res.jump_m - 0.06) < 0.01, res.jump_m  # it moved the pose back by the estimate's error
    _, err_unregistered = _painted_error(register=False)
    # at the claimed pose the stripes of colour land 6 cm beside their surfels: several times the error
    assert err < 0.1 * err_unregistered, (err, err_unregistered)


def test_a_scene_the_map_cannot_register_is_fused_where_it_claims() -> None:
    b = MapBuilder(voxel_m=0.01)
    b.add(decode_keyframe(_keyframe("rover", np.full((H, W, 3), 128, np.uint8), T_ROVER, drone=False)))
    n0 = len(b.map)
    b.add(decode_keyframe(_keyframe("drone", _texture(5), T_ROVER, drone=True)))
    assert b.drone_unregistered == 1 and b.drone_registered == 0
    res = b.last_registration
    assert res is not None and not res.accepted and "matches" in res.reason
    assert len(b.map) >= n0  # still fused (colours only): nothing lost
    assert float(np.mean(b.map.colors[:n0].astype(np.float64))) != 128.0
