"""The TUM reader on the shared real frames, and its errors on corrupt folders."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from resight_rover_sensing.tum import TumError, TumFolder

DATA = Path("/work/shared/data")
DESK = DATA / "tum_fr2_desk_pair"
ICL = DATA / "icl_livingroom5"

needs_data = pytest.mark.skipif(not DESK.is_dir() or not ICL.is_dir(), reason="shared TUM/ICL frames not present")


@needs_data
def test_reads_real_kinect_frames() -> None:
    src = TumFolder(DESK)
    assert len(src) == 2 and not src.has_groundtruth
    assert src.intrinsics.fx == pytest.approx(520.9) and src.depth_scale == 5000.0
    f = src.read()
    assert f is not None and f.rgb.shape == (480, 640, 3) and f.rgb.dtype == np.uint8
    assert f.depth_raw.dtype == np.uint16 and f.depth_m.dtype == np.float32
    d = f.depth_m[f.depth_m > 0]
    assert 0.05 < (f.depth_m == 0).mean() < 0.6  # real Kinect holes
    assert 0.5 < np.median(d) < 4.0  # a desk scene, metres
    np.testing.assert_allclose(f.depth_m, f.depth_raw / 5000.0, rtol=1e-6)
    assert src.read() is not None and src.read() is None and src.exhausted


@needs_data
def test_reads_icl_with_groundtruth() -> None:
    src = TumFolder(ICL)
    assert len(src) == 5 and src.has_groundtruth
    f0 = src.frame(0)
    assert f0.T_world_camera_truth is not None
    np.testing.assert_allclose(f0.T_world_camera_truth[:3, 3], [2.0, 2.0, -0.3])
    f4 = src.frame(4)
    assert f4.T_world_camera_truth is not None
    assert np.linalg.norm(f4.T_world_camera_truth[:3, 3] - f0.T_world_camera_truth[:3, 3]) == pytest.approx(
        0.095, abs=0.01
    )


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    dst = tmp_path / "seq"
    shutil.copytree(ICL, dst)
    for p in dst.rglob("*"):
        p.chmod(0o644 if p.is_file() else 0o755)
    dst.chmod(0o755)
    return dst


@needs_data
def test_corrupt_files_are_named(folder: Path) -> None:
    lines = (folder / "rgb.txt").read_text().splitlines()
    lines[3] = "1.033333"  # filename missing
    (folder / "rgb.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(TumError, match=r"rgb\.txt line 4: expected 'timestamp filename'"):
        TumFolder(folder)
    lines[3] = "abc rgb/1.033333.png"
    (folder / "rgb.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(TumError, match=r"rgb\.txt line 4: timestamp 'abc' is not a number"):
        TumFolder(folder)
    lines[3] = "1.033333 rgb/1.033333.png"
    (folder / "rgb.txt").write_text("\n".join(lines) + "\n")
    gt = (folder / "groundtruth.txt").read_text().splitlines()
    gt[4] = "1.066667 1 2 3 0 0 0"  # 7 fields
    (folder / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    with pytest.raises(TumError, match=r"groundtruth\.txt line 5: expected 'timestamp tx ty tz qx qy qz qw'"):
        TumFolder(folder)
    (folder / "groundtruth.txt").unlink()
    (folder / "camera.json").write_text('{"width": 640, "height": 480, "fx": 525, "fy": 525, "cx": 319.5}')
    with pytest.raises(TumError, match=r"camera\.json: missing key 'cy'"):
        TumFolder(folder)
    (folder / "camera.json").write_text('{"width": 640, "height": 480,\n "fx": 525 "fy": 525}')
    with pytest.raises(TumError, match=r"camera\.json line 2: invalid JSON"):
        TumFolder(folder)


@needs_data
def test_wrong_depth_images_rejected(folder: Path) -> None:
    src = TumFolder(folder)
    d = cv2.imread(str(folder / "depth/1.033333.png"), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(folder / "depth/1.033333.png"), d[::2, ::2])  # wrong size
    cv2.imwrite(str(folder / "depth/1.066667.png"), (d // 256).astype(np.uint8))  # 8-bit
    (folder / "depth/1.1.png").unlink(missing_ok=True)
    (folder / "depth/1.100000.png").write_bytes(b"not a png")
    assert src.frame(0).depth_m.shape == (480, 640)
    with pytest.raises(
        TumError, match=r"1\.033333\.png \(depth\.txt line 4\): depth is 320x240 but camera\.json says 640x480"
    ):
        src.frame(1)
    with pytest.raises(TumError, match=r"1\.066667\.png \(depth\.txt line 5\): depth must be a 16-bit single-channel"):
        src.frame(2)
    with pytest.raises(TumError, match=r"1\.100000\.png \(depth\.txt line 6\): missing or not an image"):
        src.frame(3)
