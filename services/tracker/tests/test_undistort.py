"""Frames of a distorting lens are mapped onto its pinhole before the geometry sees them."""

from __future__ import annotations

import cv2
import numpy as np
from resight import geometry
from resight.camera_model import CameraModel, Undistorter
from resight.v1 import drone_pb2
from resight_tracker.pipeline import TrackerConfig, TrackerPipeline

LENS = CameraModel(480, 360, 460.6, 459.5, 229.7, 175.4, (-0.12, 0.09, 0.002, -0.004, 0.0))


def _frame(rgb: np.ndarray, intr: object, seq: int) -> drone_pb2.DroneVideoFrame:
    msg = drone_pb2.DroneVideoFrame(drone_id="0", seq=seq, image=geometry.image_msg(rgb, "rgb8"))
    msg.intrinsics.CopyFrom(intr)  # type: ignore[arg-type]
    msg.header.stamp_ns = 1_000_000 * seq
    return msg


def test_a_distorted_frame_is_undistorted_once_and_tracked_with_the_pinhole() -> None:
    rng = np.random.default_rng(2)
    rgb = cv2.GaussianBlur(rng.integers(0, 255, (360, 480, 3), dtype=np.uint8), (7, 7), 2.0)
    p = TrackerPipeline(TrackerConfig(seed=1))
    p.on_video("0", _frame(rgb, LENS.intrinsics(), 1))
    track = p.drone("0")
    want = Undistorter(LENS.intrinsics()).image(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
    assert track.latest_image is not None and np.array_equal(track.latest_image, want)
    assert track.intrinsics == LENS.pinhole_intrinsics()  # what the renders are asked with
    assert not track.work_intrinsics().distortion_model
    first = track._undistorter
    p.on_video("0", _frame(rgb, LENS.intrinsics(), 2))
    assert track._undistorter is first  # maps built once per camera
    # a pinhole's frame passes as it is
    p.on_video("0", _frame(rgb, LENS.pinhole_intrinsics(), 3))
    assert np.array_equal(track.latest_image, cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
