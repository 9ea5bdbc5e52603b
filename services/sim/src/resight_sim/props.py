"""Props placed in the world on request: a printed calibration board the drone can be flown in front of.

A board is ``chessboard:COLSxROWS:SQUARE_M`` (OpenCV's convention: COLS x ROWS *inner* corners, squares
SQUARE_M metres across), printed black on white with a one-square white margin, as a dynamic body
(``prop/board``) so it can be moved. Its frame is OpenCV's board frame: origin at the board's centre,
x along the columns, y along the rows (down the printed face), z into the board; the printed face looks
along −z. Inner corner (i, j) (column i, row j) is at ((i − (COLS−1)/2)·SQUARE, (j − (ROWS−1)/2)·SQUARE, 0).

Every square is exactly ``TEXELS_PER_SQUARE`` texels, so the square edges are texel edges: the nearest-texel
renderers draw them at their true place (no blur, no shift), and the corners are where the geometry says.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from resight_sim.meshing import Quad

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]

BOARD_BODY = "prop/board"
TEXELS_PER_SQUARE = 24
BLACK, WHITE = 25, 235


@dataclass(frozen=True)
class BoardSpec:
    cols: int  # inner corners along x
    rows: int  # inner corners along y
    square_m: float

    @property
    def size_m(self) -> tuple[float, float]:
        """The printed sheet (the squares and a one-square margin all round)."""
        return ((self.cols + 3) * self.square_m, (self.rows + 3) * self.square_m)

    def corners_board(self) -> F64:
        """Inner corners (COLS·ROWS, 3) in the board frame, row by row (OpenCV's order)."""
        i, j = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        x = (i.reshape(-1) - (self.cols - 1) / 2) * self.square_m
        y = (j.reshape(-1) - (self.rows - 1) / 2) * self.square_m
        return np.stack([x, y, np.zeros_like(x)], 1)


_BOARD = re.compile(r"^chessboard:(\d+)x(\d+):([0-9.]+)$")


def parse_board(text: str) -> BoardSpec:
    """``chessboard:9x6:0.04`` → BoardSpec; ValueError naming what is wrong."""
    m = _BOARD.match(text.strip())
    if m is None:
        raise ValueError(
            f"calibration board {text!r}: expected chessboard:COLSxROWS:SQUARE_M, e.g. chessboard:9x6:0.04"
        )
    cols, rows, sq = int(m.group(1)), int(m.group(2)), float(m.group(3))
    if cols < 2 or rows < 2 or not 0.005 <= sq <= 0.5:
        raise ValueError(f"calibration board {text!r}: needs >= 2 x 2 inner corners and squares of 5 mm..0.5 m")
    return BoardSpec(cols, rows, sq)


def chessboard_texture(spec: BoardSpec, texels: int = TEXELS_PER_SQUARE) -> U8:
    """The printed sheet: (ROWS+3) x (COLS+3) squares, the outer ring white, the top-left square black."""
    ny, nx = spec.rows + 1, spec.cols + 1  # squares of the pattern
    j, i = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    squares = np.where((i + j) % 2 == 0, BLACK, WHITE).astype(np.uint8)
    sheet = np.full((ny + 2, nx + 2), WHITE, np.uint8)
    sheet[1:-1, 1:-1] = squares
    img = np.repeat(np.repeat(sheet, texels, 0), texels, 1)
    return np.ascontiguousarray(np.repeat(img[..., None], 3, 2))


def board_quads(spec: BoardSpec) -> list[Quad]:
    """The board in its own frame: one quad, texture columns along x, rows along y."""
    w, h = spec.size_m
    return [
        Quad(
            np.array([-w / 2, -h / 2, 0.0]),
            np.array([w, 0.0, 0.0]),
            np.array([0.0, h, 0.0]),
            chessboard_texture(spec),
            BOARD_BODY,
        )
    ]


def facing(position_m: tuple[float, float, float], yaw_rad: float) -> F64:
    """``T_world_board`` of an upright board at ``position_m`` (its centre) whose printed face looks along
    world heading ``yaw_rad + π`` (towards a viewer looking along ``yaw_rad``)."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    fwd = np.array([c, s, 0.0])  # the board's z: away from the viewer
    right = np.array([s, -c, 0.0])  # the viewer's right: the board's x
    down = np.array([0.0, 0.0, -1.0])
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = right, down, fwd, position_m
    return T


def _look_at(eye: F64, target: F64, down: F64) -> F64:
    """A camera pose (OpenCV axes) at ``eye`` looking at ``target``, its y axis as close to ``down`` as can be."""
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(down, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def board_poses_in_camera(
    spec: BoardSpec,
    project: Callable[[F64], F64],
    width: int,
    height: int,
    n: int,
    rng: np.random.Generator,
    margin_px: float = 20.0,
) -> list[F64]:
    """``n`` poses ``T_camera_board`` a person would hold a board at for a calibration: 0.45–1.0 m away,
    tilted up to 40° about both board axes, rolled up to 25°, aimed so that the board's picture moves
    over the centre and the corners of the image; each with every inner corner at least ``margin_px``
    inside the picture (``project``: camera-frame points (N, 3) → pixels (N, 2), the lens included)."""
    out: list[F64] = []
    corners = spec.corners_board()
    tries = 0
    while len(out) < n and tries < 200 * n:
        tries += 1
        a, b = np.radians(rng.uniform(-40, 40, 2))
        dist = rng.uniform(0.45, 1.0)
        ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
        view_dir = np.array([sb * ca, -sa, -cb * ca])  # from the board towards the camera (board's −z side)
        aim = np.array([rng.uniform(-1, 1) * spec.size_m[0] * 0.45, rng.uniform(-1, 1) * spec.size_m[1] * 0.45, 0.0])
        roll = np.radians(rng.uniform(-25, 25))
        down = np.array([-np.sin(roll), np.cos(roll), 0.0])
        T_board_camera = _look_at(aim + dist * view_dir, aim, down)
        T_camera_board = np.asarray(np.linalg.inv(T_board_camera), np.float64)
        pc = corners @ T_camera_board[:3, :3].T + T_camera_board[:3, 3]
        if np.any(pc[:, 2] < 0.1):
            continue
        uv = project(pc)
        if (
            (uv.min(0) >= margin_px).all()
            and uv[:, 0].max() <= width - 1 - margin_px
            and uv[:, 1].max() <= height - 1 - margin_px
        ):
            out.append(T_camera_board)
    if len(out) < n:
        raise ValueError(f"only {len(out)} of {n} board poses keep the whole board in the picture")
    return out
