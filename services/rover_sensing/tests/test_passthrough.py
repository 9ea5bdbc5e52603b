"""The simulator camera's raw images are republished as they came (no decode → re-encode): the frame
and the keyframe rover_sensing sends are byte for byte the ones re-encoding the arrays gives."""

from __future__ import annotations

import dataclasses

import numpy as np
from resight import geometry
from resight.testing import garbage as g
from resight.v1 import rover_pb2
from resight_rover_sensing.pipeline import RoverSensingPipeline, RoverSetup
from resight_rover_sensing.sources import sample_from_frame


def sim_frame(seed: int, w: int = 64, h: int = 48) -> rover_pb2.RgbdFrame:
    rng = np.random.default_rng(seed)
    msg = g.valid_rgbd_frame(w, h)
    msg.color.CopyFrom(geometry.image_msg(rng.integers(0, 256, (h, w, 3), dtype=np.uint8), "rgb8"))
    depth = rng.integers(300, 5000, (h, w)).astype(np.uint16)
    depth[rng.random((h, w)) < 0.1] = 0  # holes
    msg.depth.CopyFrom(geometry.image_msg(depth, "16UC1"))
    return msg


def test_frames_and_keyframes_are_the_re_encoded_ones_byte_for_byte() -> None:
    setup = RoverSetup(relocalize=False, local_map=False, poses_from_source=False)
    through, encoded = RoverSensingPipeline(setup), RoverSensingPipeline(setup)
    keyframes = 0
    for k in range(3):
        msg = sim_frame(k)
        s = sample_from_frame(msg)
        assert s.color_image is not None and s.depth_image is not None
        assert s.color_image.data == msg.color.data and s.depth_image.data == msg.depth.data
        plain = dataclasses.replace(s, color_image=None, depth_image=None)
        a, b = through.on_frame(s, 1000 + k), encoded.on_frame(plain, 1000 + k)
        assert a.frame.SerializeToString(deterministic=True) == b.frame.SerializeToString(deterministic=True)
        assert (a.keyframe is None) == (b.keyframe is None)
        if a.keyframe is not None and b.keyframe is not None:
            keyframes += 1
            assert a.keyframe.SerializeToString(deterministic=True) == b.keyframe.SerializeToString(deterministic=True)
    assert keyframes == 1  # the first frame is a keyframe, the rover has not moved since


def test_a_padded_or_other_image_is_re_encoded() -> None:
    msg = sim_frame(7)
    msg.color.step = 0  # the reader ignores the step; the republished frame carries image_msg's
    s = sample_from_frame(msg)
    assert s.color_image is None and s.depth_image is not None
    assert s.color_msg().step == msg.color.width * 3 and s.color_msg().data == msg.color.data
