"""A camera's intrinsics and lens distortion, as the ROS ``camera_info`` YAML file keeps them.

``CameraModel`` is OpenCV's pinhole + plumb_bob (radial-tangential) model: a point (X, Y, Z) in the
camera frame (OpenCV: x right, y down, z forward) projects to normalised (x, y) = (X/Z, Y/Z), is
distorted with ``[k1, k2, p1, p2, k3]`` (OpenCV's ``projectPoints``, ROS's ``plumb_bob``), then
u = fx·x_d + cx, v = fy·y_d + cy. The coefficients act on normalised coordinates, so the same ones
hold at any image scale.

The file layout is ROS ``camera_info``'s (``camera_calibration_parsers``): image_width, image_height,
camera_name, camera_matrix {rows, cols, data}, distortion_model, distortion_coefficients,
rectification_matrix, projection_matrix. ``resight calibrate camera`` writes one; drone_link reads one
(``RESIGHT_DRONE_LINK_CAMERA_FILE``) and attaches it to every video frame's ``CameraIntrinsics``.

:class:`Undistorter` maps an image or pixel coordinates of such a camera onto the pinhole with the
same fx, fy, cx, cy (what the renderer draws), with OpenCV's precomputed maps (built once per camera).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml

from resight import geometry
from resight.v1 import common_pb2

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]

PLUMB_BOB = "plumb_bob"
NO_DISTORTION = (0.0, 0.0, 0.0, 0.0, 0.0)


class CameraFileError(ValueError):
    """A camera_info file that cannot be read; the message names the file and the field."""


@dataclass(frozen=True)
class CameraModel:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, float, float, float, float] = NO_DISTORTION  # k1, k2, p1, p2, k3
    name: str = "camera"

    def __post_init__(self) -> None:
        geometry.check_intrinsics(self.pinhole_intrinsics())
        if len(self.distortion) != 5 or not all(math.isfinite(c) for c in self.distortion):
            raise ValueError(f"distortion must be 5 finite numbers (k1, k2, p1, p2, k3), got {self.distortion}")

    @property
    def K(self) -> F64:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def D(self) -> F64:
        return np.asarray(self.distortion, np.float64)

    @property
    def distorted(self) -> bool:
        return any(c != 0.0 for c in self.distortion)

    def pinhole_intrinsics(self) -> common_pb2.CameraIntrinsics:
        """fx, fy, cx, cy alone (no distortion): the rectified camera."""
        return geometry.intrinsics(self.width, self.height, self.fx, self.fy, self.cx, self.cy)

    def intrinsics(self) -> common_pb2.CameraIntrinsics:
        """The message a video frame carries: the pinhole and, when the lens distorts, plumb_bob."""
        intr = self.pinhole_intrinsics()
        if self.distorted:
            intr.distortion_model = PLUMB_BOB
            intr.distortion.extend(self.distortion)
        return intr

    @classmethod
    def from_intrinsics(cls, intr: common_pb2.CameraIntrinsics, name: str = "camera") -> CameraModel:
        return cls(int(intr.width), int(intr.height), intr.fx, intr.fy, intr.cx, intr.cy, distortion_of(intr), name)

    def scaled(self, s: float) -> CameraModel:
        """The same lens at ``s`` times the resolution (pixel centres stay pixel centres)."""
        p = geometry.scaled_intrinsics(self.pinhole_intrinsics(), s)
        return replace(self, width=p.width, height=p.height, fx=p.fx, fy=p.fy, cx=p.cx, cy=p.cy)

    def project(self, points_camera: npt.ArrayLike) -> F64:
        """Pixel coordinates (N, 2) of camera-frame points (N, 3), distortion included."""
        import cv2  # here, not at import: a service that only reads camera files (drone_link) loads no OpenCV

        P = np.asarray(points_camera, np.float64).reshape(-1, 3)
        uv, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), self.K, self.D)
        out: F64 = np.asarray(uv, np.float64).reshape(-1, 2)
        return out


def distortion_of(intr: common_pb2.CameraIntrinsics) -> tuple[float, float, float, float, float]:
    """``[k1, k2, p1, p2, k3]`` of a message (zeros for a pinhole); ValueError for a model it cannot use."""
    model = intr.distortion_model
    if model in ("", "none"):
        return NO_DISTORTION
    if model != PLUMB_BOB:
        raise ValueError(f"distortion model {model!r} is not supported (expected {PLUMB_BOB!r} or none)")
    d = [float(c) for c in intr.distortion]
    if len(d) not in (4, 5) or not all(math.isfinite(c) for c in d):
        raise ValueError(f"plumb_bob needs 4 or 5 finite coefficients (k1, k2, p1, p2[, k3]), got {d}")
    k1, k2, p1, p2 = d[:4]
    return (k1, k2, p1, p2, d[4] if len(d) == 5 else 0.0)


def is_distorted(intr: common_pb2.CameraIntrinsics) -> bool:
    """The message says the image is not rectified (a plumb_bob model with a coefficient not zero)."""
    return intr.distortion_model not in ("", "none") and any(c != 0.0 for c in intr.distortion)


def pinhole_of(intr: common_pb2.CameraIntrinsics) -> common_pb2.CameraIntrinsics:
    """The message without its distortion (the camera an undistorted image is taken with)."""
    return geometry.intrinsics(int(intr.width), int(intr.height), intr.fx, intr.fy, intr.cx, intr.cy)


# --- camera_info YAML ---------------------------------------------------------------------------


def _matrix(doc: dict[str, Any], key: str, rows: int, cols: int, where: str) -> list[float]:
    m = doc.get(key)
    if not isinstance(m, dict):
        raise CameraFileError(f"{where}: {key}: expected a mapping with rows, cols, data")
    data = m.get("data")
    if not isinstance(data, list) or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in data):
        raise CameraFileError(f"{where}: {key}.data: expected a list of numbers")
    if m.get("rows") != rows or m.get("cols") != cols or len(data) != rows * cols:
        raise CameraFileError(
            f"{where}: {key}: expected {rows}x{cols} ({rows * cols} numbers), "
            f"got rows={m.get('rows')} cols={m.get('cols')} with {len(data)} numbers"
        )
    return [float(x) for x in data]


def parse_camera_info(text: str, where: str = "camera_info") -> CameraModel:
    """A ``CameraModel`` from camera_info YAML text; CameraFileError names what is wrong."""
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise CameraFileError(f"{where}: not YAML: {exc}") from None
    if not isinstance(doc, dict):
        raise CameraFileError(f"{where}: expected a camera_info mapping, got {type(doc).__name__}")
    size = []
    for key in ("image_width", "image_height"):
        v = doc.get(key)
        if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
            raise CameraFileError(f"{where}: {key}: expected a positive integer, got {v!r}")
        size.append(v)
    K = _matrix(doc, "camera_matrix", 3, 3, where)
    if K[1] != 0.0 or K[3] != 0.0 or K[6:] != [0.0, 0.0, 1.0]:
        raise CameraFileError(f"{where}: camera_matrix: expected [fx, 0, cx, 0, fy, cy, 0, 0, 1], got {K}")
    model = doc.get("distortion_model", PLUMB_BOB)
    coeffs = NO_DISTORTION
    if "distortion_coefficients" in doc:
        dc = doc["distortion_coefficients"]
        n = len(dc.get("data", [])) if isinstance(dc, dict) else 0
        d = _matrix(doc, "distortion_coefficients", 1, max(n, 1), where)
        if model != PLUMB_BOB:
            if any(d):
                raise CameraFileError(f"{where}: distortion_model: {model!r} is not supported (only {PLUMB_BOB})")
        elif len(d) not in (4, 5):
            raise CameraFileError(f"{where}: distortion_coefficients: plumb_bob needs 4 or 5 numbers, got {len(d)}")
        else:
            coeffs = (d[0], d[1], d[2], d[3], d[4] if len(d) == 5 else 0.0)
    name = doc.get("camera_name", "camera")
    try:
        return CameraModel(size[0], size[1], K[0], K[4], K[2], K[5], coeffs, str(name))
    except ValueError as exc:
        raise CameraFileError(f"{where}: {exc}") from None


def read_camera_info(path: Path | str) -> CameraModel:
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise CameraFileError(f"{p}: cannot read: {exc.strerror or exc}") from None
    return parse_camera_info(text, str(p))


def _row(values: list[float]) -> str:
    return "[" + ", ".join(f"{v:.6f}" for v in values) + "]"


def camera_info_yaml(model: CameraModel) -> str:
    """The model in the camera_info layout (rectification I, projection = [K | 0]: a monocular camera)."""
    K = model.K.reshape(-1).tolist()
    P = np.hstack([model.K, np.zeros((3, 1))]).reshape(-1).tolist()
    return (
        f"image_width: {model.width}\n"
        f"image_height: {model.height}\n"
        f"camera_name: {model.name}\n"
        f"camera_matrix:\n  rows: 3\n  cols: 3\n  data: {_row(K)}\n"
        f"distortion_model: {PLUMB_BOB}\n"
        f"distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: {_row(list(model.distortion))}\n"
        f"rectification_matrix:\n  rows: 3\n  cols: 3\n  data: {_row([1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0])}\n"
        f"projection_matrix:\n  rows: 3\n  cols: 4\n  data: {_row(P)}\n"
    )


def write_camera_info(model: CameraModel, path: Path | str) -> None:
    Path(path).write_text(camera_info_yaml(model))


# --- undistortion -----------------------------------------------------------------------------


class Undistorter:
    """Images and pixels of one distorted camera mapped onto its pinhole (same fx, fy, cx, cy).

    The image maps are OpenCV's fixed-point ones (``CV_16SC2``), built once; ``image`` is one
    ``cv2.remap`` (bilinear) per call. Pixels seen outside the distorted image come out black."""

    def __init__(self, intr: common_pb2.CameraIntrinsics) -> None:
        self.source = common_pb2.CameraIntrinsics()
        self.source.CopyFrom(intr)
        self.model = CameraModel.from_intrinsics(intr)
        self.pinhole = pinhole_of(intr)
        self._maps: tuple[npt.NDArray[np.int16], npt.NDArray[np.uint16]] | None = None

    def points(self, uv: npt.ArrayLike) -> F64:
        """Pixel coordinates (N, 2) in the distorted image → the same rays' pixels in the pinhole."""
        p = np.asarray(uv, np.float64).reshape(-1, 1, 2)
        if not self.model.distorted or len(p) == 0:
            return p.reshape(-1, 2).copy()
        import cv2

        K = self.model.K
        out: F64 = np.asarray(cv2.undistortPoints(p, K, self.model.D, P=K), np.float64).reshape(-1, 2)
        return out

    def _remap(self, img: npt.NDArray[Any], interpolation: int) -> npt.NDArray[Any]:
        import cv2

        h, w = img.shape[:2]
        if (w, h) != (self.model.width, self.model.height):
            raise ValueError(f"image is {w}x{h}, the camera {self.model.width}x{self.model.height}")
        if self._maps is None:
            K = self.model.K
            m1, m2 = cv2.initUndistortRectifyMap(K, self.model.D, None, K, (w, h), cv2.CV_16SC2)
            self._maps = (np.asarray(m1, np.int16), np.asarray(m2, np.uint16))
        m1, m2 = self._maps
        return np.asarray(cv2.remap(img, m1, m2, interpolation))

    def image(self, img: U8) -> U8:
        if not self.model.distorted:
            return img
        out: U8 = np.asarray(self._remap(img, 1), np.uint8)  # cv2.INTER_LINEAR
        return out

    def valid(self) -> npt.NDArray[np.bool_]:
        """The pinhole's pixels whose ray the distorted image saw (the rest :meth:`image` paints black)."""
        ones = np.ones((self.model.height, self.model.width), np.uint8)
        return np.asarray(self._remap(ones, 0), np.uint8) > 0 if self.model.distorted else ones > 0

    def depth(self, depth_m: F32) -> F32:
        """A depth image of this camera on its pinhole: nearest neighbour (blending depths across an
        edge makes surfaces that are not there); pixels seen outside the distorted image come out 0."""
        if not self.model.distorted:
            return depth_m
        out: F32 = np.asarray(self._remap(np.asarray(depth_m, np.float32), 0), np.float32)  # cv2.INTER_NEAREST
        return out
