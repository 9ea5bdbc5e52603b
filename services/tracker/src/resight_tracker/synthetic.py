"""A small analytic scene (textured wall + floor + side wall) for VO tests and the benchmark when the
simulator is not wanted: exact images and depth for any camera pose, from seeded noise textures."""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt
from resight import geometry

F64 = npt.NDArray[np.float64]


class PlaneScene:
    """Walls at x = ``wall_x`` (front), y = ``side_y`` (left) and the floor z = 0, each textured."""

    def __init__(self, seed: int = 0, wall_x: float = 3.0, side_y: float = 2.5, tex_px_per_m: float = 200.0) -> None:
        rng = np.random.default_rng(seed)
        self.wall_x, self.side_y, self.ppm = wall_x, side_y, tex_px_per_m
        self.textures = [self._texture(rng) for _ in range(3)]

    @staticmethod
    def _texture(rng: np.random.Generator, size: int = 1024) -> npt.NDArray[np.float32]:
        tex = np.zeros((size, size), np.float32)
        for cell, amp in ((64, 0.5), (16, 0.3), (4, 0.2)):
            small = rng.random((size // cell + 2, size // cell + 2)).astype(np.float32)
            tex += (
                amp
                * cv2.resize(small, (size + 2 * cell, size + 2 * cell), interpolation=cv2.INTER_CUBIC)[
                    cell : cell + size, cell : cell + size
                ]
            )
        return np.asarray(np.clip(tex * 255.0, 0, 255), dtype=np.float32)

    def render(
        self, T_world_camera: F64, K: F64, width: int, height: int
    ) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32]]:
        """RGB image (H×W×3) and depth along the camera z (m) seen from ``T_world_camera``."""
        u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
        rays_c = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
        R, o = T_world_camera[:3, :3], T_world_camera[:3, 3]
        d = rays_c @ R.T  # world direction per pixel (z_cam = 1)
        best_t = np.full(u.shape, np.inf)
        img = np.zeros(u.shape, np.float32)
        planes = ((0, self.wall_x, (1, 2)), (1, self.side_y, (0, 2)), (2, 0.0, (0, 1)))
        for k, (axis, value, (a, b)) in enumerate(planes):
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (value - o[axis]) / d[..., axis]
            hit = (t > 0.05) & (t < best_t)
            pa = o[a] + t * d[..., a]
            pb = o[b] + t * d[..., b]
            mx = ((pa * self.ppm) % 1024).astype(np.float32)
            my = ((pb * self.ppm) % 1024).astype(np.float32)
            vals = cv2.remap(self.textures[k], mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
            img = np.where(hit, vals, img)
            best_t = np.where(hit, t, best_t)
        depth = np.where(np.isfinite(best_t), best_t, 0.0).astype(np.float32)  # t is depth when z_cam = 1
        g = np.clip(img, 0, 255).astype(np.uint8)
        return np.repeat(g[..., None], 3, axis=2), depth


def drone_camera(T_world_body: F64) -> F64:
    return geometry.camera_from_body(T_world_body)
