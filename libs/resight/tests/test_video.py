"""resight.video: access units cut and recognised, decoded in order, gaps and garbage waited out."""

from __future__ import annotations

import numpy as np
import pytest
from resight import video
from resight.testing.h264 import H264Stream

W, H, GOP = 320, 240, 10


def _pattern(i: int) -> np.ndarray:
    """A textured frame that moves 3 px a frame (Y only matters here; grey RGB)."""
    rng = np.random.default_rng(0)
    base = rng.integers(0, 256, (H, W + 200), dtype=np.uint8)
    import cv2

    base = cv2.GaussianBlur(base, (0, 0), 2.0)
    g = np.ascontiguousarray(base[:, 3 * i : 3 * i + W])
    return np.dstack([g, g, g])


def _stream(n: int = 40) -> tuple[list[bytes], list[np.ndarray]]:
    enc = H264Stream(W, H, gop=GOP, bit_rate=2_000_000)
    units, frames = [], []
    for i in range(n):
        rgb = _pattern(i)
        units.append(enc.encode(rgb))
        frames.append(rgb[..., 0])
    return units, frames


@pytest.fixture(scope="module")
def stream() -> tuple[list[bytes], list[np.ndarray]]:
    return _stream()


def test_units_are_cut_back_apart_and_key_frames_found(stream: tuple[list[bytes], list[np.ndarray]]) -> None:
    units, _ = stream
    assert all(units)
    assert video.split_access_units(b"".join(units)) == units
    assert video.split_access_units(units[3]) == [units[3]]
    assert [i for i, u in enumerate(units) if video.is_keyframe(u)] == [0, 10, 20, 30]
    types = {t for _s, t in video.nal_units(units[0])}
    assert {video.NAL_SPS, video.NAL_PPS, video.NAL_IDR} <= types


def test_decodes_every_unit_to_its_luma(stream: tuple[list[bytes], list[np.ndarray]]) -> None:
    units, frames = stream
    dec = video.H264Decoder()
    errs = []
    for seq, (u, truth) in enumerate(zip(units, frames, strict=True), start=1):
        f = dec.decode(u, seq)
        assert f is not None and f.seq == seq
        y = f.luma()
        assert y.shape == (H, W) and y.dtype == np.uint8
        # limited-range Y of a grey RGB frame: 16 + 219/255 · g
        errs.append(float(np.abs(y.astype(float) - (16 + truth.astype(float) * 219 / 255)).mean()))
    assert dec.decoded == len(units) and dec.gaps == 0 and dec.errors == 0
    assert max(errs) < 4.0, errs


def test_a_lost_unit_waits_for_the_next_key_frame(stream: tuple[list[bytes], list[np.ndarray]]) -> None:
    units, _ = stream
    dec = video.H264Decoder()
    got = {}
    for seq, u in enumerate(units[:15], start=1):
        if seq == 5:
            continue  # lost on the way
        got[seq] = dec.decode(u, seq) is not None
    assert [s for s, ok in got.items() if not ok] == [6, 7, 8, 9, 10]
    assert got[11] and got[4]  # unit 11 is the key frame (index 10)
    assert dec.gaps == 1 and dec.waiting == 5
    # seq going back: another stream (drone_link restarted), decoded afresh from its key frame
    assert dec.decode(units[15], 3) is None and dec.restarts == 1 and not dec.synced
    assert dec.decode(units[20], 4) is not None


def test_starts_at_a_key_frame_and_survives_garbage(stream: tuple[list[bytes], list[np.ndarray]]) -> None:
    units, _ = stream
    dec = video.H264Decoder()
    assert dec.decode(units[5], 1) is None and not dec.synced  # joined mid-group
    assert dec.decode(units[10], 2) is not None and dec.synced
    garbage = b"\x00\x00\x00\x01\x65" + bytes(range(256)) * 4  # an "IDR" slice of noise
    dec.decode(garbage, 3, keyframe=True)
    out = [dec.decode(units[i], s) for s, i in ((4, 11), (5, 12), (6, 20))]
    assert out[2] is not None  # back at the next key frame whatever the garbage did


def test_decode_group_gives_the_last_picture(stream: tuple[list[bytes], list[np.ndarray]]) -> None:
    units, frames = stream
    group = [(seq, units[seq - 1]) for seq in range(21, 28)]  # key frame at index 20 (seq 21) … seq 27
    f = video.decode_group(group)
    assert f is not None and f.seq == 27
    assert float(np.abs(f.luma().astype(float) - (16 + frames[26].astype(float) * 219 / 255)).mean()) < 4.0
    assert video.decode_group([(seq, units[seq - 1]) for seq in range(23, 28)]) is None  # no key frame
