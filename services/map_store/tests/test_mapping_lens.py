"""A drone scene from a distorting lens colours the surfels its pixels' rays really hit."""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt
from resight import camera_model
from resight.geometry import T_to_pose, image_msg, intrinsics
from resight.v1 import common_pb2, map_pb2
from resight_map_store.mapping import MapBuilder, decode_keyframe

W, H = 160, 120
PINHOLE = intrinsics(W, H, 140.0, 140.0, 79.5, 59.5)
STRIPE_PX = 8  # the wall's stripes, as wide as the pinhole sees them


def _lens() -> common_pb2.CameraIntrinsics:
    lens = common_pb2.CameraIntrinsics()
    lens.CopyFrom(PINHOLE)
    lens.distortion_model = camera_model.PLUMB_BOB
    lens.distortion.extend([0.25, 0.0, 0.0, 0.0, 0.0])  # pincushion: the pinhole's rim is outside what it saw
    return lens


def _stripes(u_px: npt.NDArray[np.float64]) -> npt.NDArray[np.uint8]:
    """The wall's colour at pinhole column ``u``: green and magenta stripes."""
    odd = (np.floor(u_px / STRIPE_PX).astype(np.int64) % 2).astype(bool)
    return np.where(odd[..., None], np.array([255, 0, 255], np.uint8), np.array([0, 255, 0], np.uint8))


def _keyframe(
    kid: str, rgb: npt.NDArray[np.uint8], intr: common_pb2.CameraIntrinsics, drone: bool
) -> map_pb2.MapKeyframe:
    kf = map_pb2.MapKeyframe(
        header=common_pb2.Header(stamp_ns=1, frame_id="world"),
        keyframe_id=kid,
        vehicle_id="drone/0" if drone else "rover/0",
        source=map_pb2.MapKeyframe.SOURCE_DRONE if drone else map_pb2.MapKeyframe.SOURCE_ROVER,
        T_world_camera=T_to_pose(np.eye(4)),
        intrinsics=intr,
        color=image_msg(rgb, "rgb8"),
        depth_scale=1000.0,
    )
    if not drone:
        kf.depth.CopyFrom(image_msg(np.full((H, W), 2000, np.uint16), "16UC1"))
    return kf


def _wrong_colour_fraction(builder: MapBuilder) -> tuple[float, int]:
    """Of the surfels whose stripe is unambiguous, the fraction painted with the other stripe's colour,
    and how many were painted black (a ray the lens never saw)."""
    m = builder.map
    p = m.points.astype(np.float64)
    u = PINHOLE.fx * p[:, 0] / p[:, 2] + PINHOLE.cx
    inside = np.abs((u / STRIPE_PX) - np.round(u / STRIPE_PX)) > 0.25  # not on a stripe's border
    want = _stripes(u[inside]).astype(np.int64)
    other = _stripes(u[inside] + STRIPE_PX).astype(np.int64)
    got = m.colors[inside].astype(np.int64)
    wrong = np.abs(got - other).max(axis=1) < np.abs(got - want).max(axis=1)
    black = int(np.sum(m.colors.astype(np.int64).max(axis=1) < 40))
    return float(np.mean(wrong)), black


def _drone_scene() -> npt.NDArray[np.uint8]:
    """What the distorting lens sees of the striped wall: each pixel's ray hits the pinhole column
    its undistorted coordinates give."""
    uv = np.stack(np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64)), -1).reshape(-1, 2)
    und = camera_model.Undistorter(_lens()).points(uv)
    return _stripes(und[:, 0]).reshape(H, W, 3)


def test_a_distorted_drone_scene_is_rectified_before_it_paints_the_map() -> None:
    b = MapBuilder(voxel_m=0.01)
    grey = np.full((H, W, 3), 128, np.uint8)
    b.add(decode_keyframe(_keyframe("rover", grey, PINHOLE, drone=False)))
    assert len(b.map) > 1000
    d = decode_keyframe(_keyframe("drone", _drone_scene(), _lens(), drone=True))
    assert not camera_model.is_distorted(d.intr) and (d.intr.fx, d.intr.cx) == (PINHOLE.fx, PINHOLE.cx)
    b.add(d)
    rectified, black = _wrong_colour_fraction(b)

    # the same scene painted as it came (the lens ignored): the stripes at the sides land on the wrong surfels
    b2 = MapBuilder(voxel_m=0.01)
    b2.add(decode_keyframe(_keyframe("rover", grey, PINHOLE, drone=False)))
    b2.add(decode_keyframe(_keyframe("drone", _drone_scene(), PINHOLE, drone=True)))
    as_it_came, _ = _wrong_colour_fraction(b2)
    assert rectified < 0.02, rectified
    assert as_it_came > 0.10, as_it_came
    assert black == 0  # the rim the lens did not see leaves the rover's colour alone


def test_a_distorted_rgbd_keyframe_keeps_its_depth_edges() -> None:
    """Depth is rectified by nearest neighbour: no depth between a near and a far surface appears."""
    depth = np.full((H, W), 3000, np.uint16)
    depth[:, : W // 2] = 1000  # a near surface on the left half, a far one on the right
    kf = _keyframe("rover", np.full((H, W, 3), 128, np.uint8), _lens(), drone=False)
    kf.depth.CopyFrom(image_msg(depth, "16UC1"))
    d = decode_keyframe(kf)
    assert d.depth_m is not None
    values = np.unique(np.round(d.depth_m[d.depth_m > 0], 3))
    assert set(values.tolist()) == {1.0, 3.0}
    # and the near/far edge sits where the pinhole puts it (column cx: the lens keeps the centre's column)
    row = d.depth_m[H // 2]
    assert row[int(PINHOLE.cx) - 1] == 1.0 and row[int(PINHOLE.cx) + 2] == 3.0
    assert cv2.__version__  # OpenCV is what the rectification runs on (the map store's image extra)
