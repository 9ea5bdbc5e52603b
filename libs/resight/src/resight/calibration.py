"""``resight calibrate camera``: a camera's intrinsics and lens distortion from photos of a board.

    resight calibrate camera --images DIR [--board chessboard:9x6:0.025 | charuco:5x7:0.04:0.03:DICT_5X5_100]
                             --out FILE [--name tello] [--json]

The board: ``chessboard:COLSxROWS:SQUARE_M`` counts *inner* corners (OpenCV's convention: a board of
10 x 7 squares has 9 x 6); ``charuco:COLSxROWS:SQUARE_M:MARKER_M[:DICT]`` counts *squares* (OpenCV's
``CharucoBoard``), default dictionary DICT_5X5_100. Every image in DIR (png, jpg, jpeg, bmp, tif) is
searched for the board; the ones where it is found are calibrated together with OpenCV's
``calibrateCamera`` (plumb_bob: k1, k2, p1, p2, k3), corners refined to a tenth of a pixel first.
The result is written in the ROS ``camera_info`` YAML layout (:mod:`resight.camera_model`), which drone_link
loads (``RESIGHT_DRONE_LINK_CAMERA_FILE``). Output (``--json``): ``{"out", "images", "used",
"rms_px", "fx", "fy", "cx", "cy", "distortion", "width", "height"}``.

Take 15 or more views: the board filling a good part of the picture, tilted up to ~45° in both axes,
near the corners of the image as well as its centre (the corners are where distortion shows).
"""

from __future__ import annotations

import argparse
import json
import logging
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from resight.camera_model import CameraModel, write_camera_info

log = logging.getLogger(__name__)

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class CalibrationError(ValueError):
    """Calibration could not be done; the message says why (no images, no board found, ...)."""


@dataclass(frozen=True)
class Board:
    kind: str  # "chessboard" | "charuco"
    cols: int  # chessboard: inner corners; charuco: squares
    rows: int
    square_m: float
    marker_m: float = 0.0
    dictionary: str = "DICT_5X5_100"

    def object_points(self) -> F32:
        """Chessboard inner corners (COLS·ROWS, 3) in the board plane, row by row, from the first."""
        i, j = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        p = np.stack([i.reshape(-1), j.reshape(-1), np.zeros(self.cols * self.rows)], 1) * self.square_m
        return p.astype(np.float32)


_CHESS = re.compile(r"^chessboard:(\d+)x(\d+):([0-9.eE+-]+)$")
_CHARUCO = re.compile(r"^charuco:(\d+)x(\d+):([0-9.eE+-]+):([0-9.eE+-]+)(?::(DICT_\w+))?$")


def parse_board(text: str) -> Board:
    t = text.strip()
    if m := _CHESS.match(t):
        b = Board("chessboard", int(m.group(1)), int(m.group(2)), float(m.group(3)))
        if b.cols < 2 or b.rows < 2:
            raise CalibrationError(f"board {text!r}: a chessboard needs at least 2 x 2 inner corners")
    elif m := _CHARUCO.match(t):
        b = Board(
            "charuco",
            int(m.group(1)),
            int(m.group(2)),
            float(m.group(3)),
            float(m.group(4)),
            m.group(5) or "DICT_5X5_100",
        )
        if b.cols < 3 or b.rows < 3:
            raise CalibrationError(f"board {text!r}: a ChArUco board needs at least 3 x 3 squares")
        if not 0 < b.marker_m < b.square_m:
            raise CalibrationError(f"board {text!r}: the marker must be smaller than the square")
        if not hasattr(cv2.aruco, b.dictionary):
            raise CalibrationError(f"board {text!r}: unknown ArUco dictionary {b.dictionary}")
    else:
        raise CalibrationError(
            f"board {text!r}: expected chessboard:COLSxROWS:SQUARE_M or charuco:COLSxROWS:SQUARE_M:MARKER_M[:DICT]"
        )
    if not b.square_m > 0:
        raise CalibrationError(f"board {text!r}: the square size must be positive (metres)")
    return b


@dataclass
class Views:
    """The board's corners found in each image: object points (board frame, m) and pixels."""

    size: tuple[int, int] | None = None  # (width, height)
    names: list[str] = field(default_factory=list)
    object_points: list[F32] = field(default_factory=list)
    image_points: list[F32] = field(default_factory=list)
    rejected: list[str] = field(default_factory=list)


_SUBPIX = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 0.001)


def find_chessboard(gray: U8, board: Board) -> F32 | None:
    """The inner corners (N, 1, 2) refined to sub-pixel, or None when the board is not (wholly) seen."""
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH + cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(gray, (board.cols, board.rows), flags=flags)
    if not ok:
        return None
    out: F32 = np.asarray(cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), _SUBPIX), np.float32)
    return out


def _charuco(board: Board) -> tuple[cv2.aruco.CharucoBoard, cv2.aruco.CharucoDetector]:
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, board.dictionary))
    cb = cv2.aruco.CharucoBoard((board.cols, board.rows), board.square_m, board.marker_m, dictionary)
    return cb, cv2.aruco.CharucoDetector(cb)


def add_view(views: Views, name: str, image: U8, board: Board) -> bool:
    """Look for the board in one image (RGB/BGR or grey); keep its corners when found."""
    gray = image if image.ndim == 2 else np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), np.uint8)
    size = (gray.shape[1], gray.shape[0])
    if views.size is None:
        views.size = size
    elif size != views.size:
        raise CalibrationError(f"{name}: {size[0]}x{size[1]}, the other images are {views.size[0]}x{views.size[1]}")
    if board.kind == "chessboard":
        corners = find_chessboard(gray, board)
        obj = board.object_points()
    else:
        cb, det = _charuco(board)
        ch_corners, ch_ids, _, _ = det.detectBoard(gray)
        corners = None
        if ch_ids is not None and len(ch_ids) >= 6:
            obj, img = cb.matchImagePoints(ch_corners, ch_ids)  # type: ignore[call-overload]  # stub: a list
            corners, obj = img.astype(np.float32), obj.astype(np.float32).reshape(-1, 3)
    if corners is None:
        views.rejected.append(name)
        return False
    views.names.append(name)
    views.object_points.append(obj.reshape(-1, 1, 3).astype(np.float32))
    views.image_points.append(corners.reshape(-1, 1, 2).astype(np.float32))
    return True


@dataclass(frozen=True)
class Calibration:
    model: CameraModel
    rms_px: float
    per_view_rms_px: list[float]


def calibrate(views: Views, name: str = "camera") -> Calibration:
    """OpenCV's ``calibrateCamera`` (plumb_bob, 5 coefficients) over the views."""
    if views.size is None or len(views.names) < 3:
        raise CalibrationError(
            f"the board was found in {len(views.names)} image(s) ({len(views.rejected)} without it): "
            "calibration needs at least 3 (15 or more for a good one)"
        )
    w, h = views.size
    rms, K, D, rvecs, tvecs = cv2.calibrateCamera(views.object_points, views.image_points, (w, h), None, None)
    per_view = []
    for obj, img, r, t in zip(views.object_points, views.image_points, rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(obj, r, t, K, D)
        per_view.append(float(np.sqrt(np.mean(np.sum((proj - img) ** 2, axis=2)))))
    d = [float(x) for x in np.asarray(D).reshape(-1)[:5]]
    d += [0.0] * (5 - len(d))
    model = CameraModel(
        w, h, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), (d[0], d[1], d[2], d[3], d[4]), name
    )
    return Calibration(model, float(rms), per_view)


def image_files(folder: Path) -> list[Path]:
    if not folder.is_dir():
        raise CalibrationError(f"--images {folder}: not a folder")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise CalibrationError(f"--images {folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
    return files


def calibrate_folder(folder: Path, board: Board, name: str = "camera") -> tuple[Calibration, Views]:
    views = Views()
    for p in image_files(folder):
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise CalibrationError(f"{p}: not an image OpenCV can read")
        add_view(views, p.name, np.asarray(img, np.uint8), board)
    return calibrate(views, name), views


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--images", type=Path, required=True, help="folder of photos of the board")
    parser.add_argument(
        "--board",
        default="chessboard:9x6:0.025",
        help="chessboard:COLSxROWS:SQUARE_M (inner corners) "
        "or charuco:COLSxROWS:SQUARE_M:MARKER_M[:DICT] (squares); default %(default)s",
    )
    parser.add_argument("--out", type=Path, required=True, help="camera_info YAML to write")
    parser.add_argument("--name", default="camera", help="camera_name in the file")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    try:
        board = parse_board(args.board)
        cal, views = calibrate_folder(args.images, board, args.name)
    except CalibrationError as exc:
        print(f"resight calibrate camera: {exc}", file=sys.stderr)  # noqa: T201 (CLI output)
        return 2
    write_camera_info(cal.model, args.out)
    m = cal.model
    out = {
        "out": str(args.out),
        "images": len(views.names) + len(views.rejected),
        "used": len(views.names),
        "rejected": views.rejected,
        "rms_px": round(cal.rms_px, 4),
        "width": m.width,
        "height": m.height,
        "fx": round(m.fx, 3),
        "fy": round(m.fy, 3),
        "cx": round(m.cx, 3),
        "cy": round(m.cy, 3),
        "distortion": [round(c, 6) for c in m.distortion],
    }
    if args.json:
        print(json.dumps(out))  # noqa: T201 (CLI output)
    else:
        for k, v in out.items():
            print(f"{k}: {v}")  # noqa: T201 (CLI output)
    return 0
