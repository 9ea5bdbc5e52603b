"""A folder in the TUM RGB-D layout as an RGB-D source.

Layout: ``rgb.txt`` and ``depth.txt`` (``timestamp filename`` per line, ``#`` comments),
optional ``groundtruth.txt`` (``timestamp tx ty tz qx qy qz qw``, camera→world), 16-bit depth
PNGs in ``depth_scale`` units per metre, and ``camera.json`` with ``width height fx fy cx cy
depth_scale``. Every error names the file (and line) that is wrong.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
from resight.geometry import check_intrinsics, image_msg, intrinsics, make_T, quat_to_R
from resight.v1 import common_pb2


class TumError(ValueError):
    """A missing or malformed file of a TUM folder; the message names the file and line."""


@dataclass
class RgbdSample:
    """One RGB-D frame: rgb8 colour, depth in metres (0 = none) and the raw 16-bit depth."""

    stamp_s: float
    rgb: npt.NDArray[np.uint8]
    depth_m: npt.NDArray[np.float32]
    depth_raw: npt.NDArray[np.uint16]
    depth_scale: float
    intrinsics: common_pb2.CameraIntrinsics
    T_world_camera_truth: npt.NDArray[np.float64] | None = None  # ground truth when the source has it
    T_world_camera_odom: npt.NDArray[np.float64] | None = None  # what odometry claims, when known
    # the raw rgb8 / 16UC1 images ``rgb`` and ``depth_raw`` were read from, when they came as such over
    # the bus: republished as they are (no re-encoding; what ``geometry.image_msg`` of the arrays gives)
    color_image: common_pb2.Image | None = None
    depth_image: common_pb2.Image | None = None

    def color_msg(self) -> common_pb2.Image:
        """``rgb`` as an rgb8 Image message."""
        return self.color_image if self.color_image is not None else image_msg(self.rgb, "rgb8")

    def depth_msg(self) -> common_pb2.Image:
        """``depth_raw`` as a 16UC1 Image message."""
        return self.depth_image if self.depth_image is not None else image_msg(self.depth_raw, "16UC1")


def _lines(path: Path) -> Iterator[tuple[int, list[str]]]:
    if not path.is_file():
        raise TumError(f"{path}: missing file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise TumError(f"{path}: unreadable ({exc})") from None
    for no, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if line and not line.startswith("#"):
            yield no, line.split()


def _stamp(path: Path, no: int, text: str) -> float:
    try:
        t = float(text)
    except ValueError:
        raise TumError(f"{path} line {no}: timestamp {text!r} is not a number") from None
    if not math.isfinite(t):
        raise TumError(f"{path} line {no}: timestamp {text!r} is not finite")
    return t


def read_list(path: Path) -> list[tuple[float, str, int]]:
    """(timestamp, relative file, line number) of an rgb.txt / depth.txt."""
    out = []
    for no, parts in _lines(path):
        if len(parts) != 2:
            raise TumError(f"{path} line {no}: expected 'timestamp filename', got {len(parts)} fields")
        out.append((_stamp(path, no, parts[0]), parts[1], no))
    if not out:
        raise TumError(f"{path}: no entries")
    return out


def read_groundtruth(path: Path) -> list[tuple[float, npt.NDArray[np.float64]]]:
    """(timestamp, T_world_camera) of a groundtruth.txt."""
    out = []
    for no, parts in _lines(path):
        if len(parts) != 8:
            raise TumError(f"{path} line {no}: expected 'timestamp tx ty tz qx qy qz qw', got {len(parts)} fields")
        try:
            v = [float(p) for p in parts[1:]]
        except ValueError:
            raise TumError(f"{path} line {no}: pose values must be numbers") from None
        if not all(math.isfinite(x) for x in v) or math.sqrt(sum(q * q for q in v[3:])) < 1e-6:
            raise TumError(f"{path} line {no}: non-finite pose or zero quaternion")
        out.append((_stamp(path, no, parts[0]), make_T(quat_to_R(v[3], v[4], v[5], v[6]), v[:3])))
    return out


def read_camera(path: Path) -> tuple[common_pb2.CameraIntrinsics, float]:
    """(intrinsics, depth_scale) of a camera.json."""
    if not path.is_file():
        raise TumError(f"{path}: missing file")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise TumError(f"{path}: unreadable ({exc})") from None
    except json.JSONDecodeError as exc:
        raise TumError(f"{path} line {exc.lineno}: invalid JSON ({exc.msg})") from None
    if not isinstance(data, dict):
        raise TumError(f"{path}: expected a JSON object")
    vals: dict[str, float] = {}
    for key in ("width", "height", "fx", "fy", "cx", "cy", "depth_scale"):
        if key not in data:
            raise TumError(f"{path}: missing key {key!r}")
        v = data[key]
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise TumError(f"{path}: {key} must be a finite number, got {v!r}")
        vals[key] = float(v)
    if vals["width"] != int(vals["width"]) or vals["height"] != int(vals["height"]):
        raise TumError(f"{path}: width and height must be integers")
    intr = intrinsics(int(vals["width"]), int(vals["height"]), vals["fx"], vals["fy"], vals["cx"], vals["cy"])
    try:
        check_intrinsics(intr)
    except ValueError as exc:
        raise TumError(f"{path}: {exc}") from None
    if vals["depth_scale"] <= 0:
        raise TumError(f"{path}: depth_scale must be positive, got {vals['depth_scale']}")
    return intr, vals["depth_scale"]


def check_depth_image(depth: npt.NDArray[np.generic], intr: common_pb2.CameraIntrinsics, where: str) -> None:
    """Reject a depth image of the wrong size or type, naming where it came from."""
    if depth.dtype != np.uint16 or depth.ndim != 2:
        ch = 1 if depth.ndim == 2 else depth.shape[2]
        raise TumError(f"{where}: depth must be a 16-bit single-channel image, got {depth.dtype} with {ch} channel(s)")
    if depth.shape != (intr.height, intr.width):
        raise TumError(
            f"{where}: depth is {depth.shape[1]}x{depth.shape[0]} but camera.json says {intr.width}x{intr.height}"
        )


class TumFolder:
    """``RgbdSource`` reading a TUM-layout folder in timestamp order (rgb matched to the nearest depth)."""

    def __init__(self, root: str | Path, *, max_dt_s: float = 0.02) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise TumError(f"{self.root}: not a folder")
        self.intrinsics, self.depth_scale = read_camera(self.root / "camera.json")
        self._rgb = read_list(self.root / "rgb.txt")
        depth = read_list(self.root / "depth.txt")
        gt_path = self.root / "groundtruth.txt"
        gt = read_groundtruth(gt_path) if gt_path.exists() else []
        d_t = np.array([d[0] for d in depth])
        self._pairs: list[tuple[float, str, int, str, int, npt.NDArray[np.float64] | None]] = []
        for t, f, no in self._rgb:
            j = int(np.argmin(np.abs(d_t - t)))
            if abs(d_t[j] - t) > max_dt_s:
                continue
            T = None
            if gt:
                g_t = np.array([g[0] for g in gt])
                k = int(np.argmin(np.abs(g_t - t)))
                T = gt[k][1] if abs(g_t[k] - t) <= max_dt_s else None
            self._pairs.append((t, f, no, depth[j][1], depth[j][2], T))
        if not self._pairs:
            raise TumError(f"{self.root}: no rgb.txt entry has a depth.txt entry within {max_dt_s} s")
        self.has_groundtruth = bool(gt)
        self._next = 0

    def __len__(self) -> int:
        return len(self._pairs)

    @property
    def exhausted(self) -> bool:
        return self._next >= len(self._pairs)

    def frame(self, index: int) -> RgbdSample:
        t, rgb_f, rgb_no, d_f, d_no, T = self._pairs[index]
        rgb_path, d_path = self.root / rgb_f, self.root / d_f
        bgr = cv2.imread(str(rgb_path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise TumError(f"{rgb_path} (rgb.txt line {rgb_no}): missing or not an image")
        raw = cv2.imread(str(d_path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise TumError(f"{d_path} (depth.txt line {d_no}): missing or not an image")
        check_depth_image(raw, self.intrinsics, f"{d_path} (depth.txt line {d_no})")
        if bgr.shape[:2] != raw.shape:
            raise TumError(f"{rgb_path} (rgb.txt line {rgb_no}): colour size differs from its depth image")
        rgb: npt.NDArray[np.uint8] = np.ascontiguousarray(bgr[..., ::-1], dtype=np.uint8)
        depth_m = (raw.astype(np.float32) / np.float32(self.depth_scale)).astype(np.float32)
        raw16: npt.NDArray[np.uint16] = np.asarray(raw, dtype=np.uint16)
        return RgbdSample(t, rgb, depth_m, raw16, self.depth_scale, self.intrinsics, T)

    def read(self, timeout_s: float = 0.0) -> RgbdSample | None:
        """The next frame, or None when the folder is exhausted."""
        if self.exhausted:
            return None
        s = self.frame(self._next)
        self._next += 1
        return s

    def close(self) -> None:
        self._next = len(self._pairs)
