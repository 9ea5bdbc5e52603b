"""Procedural, seeded textures rich in corners and blobs for SIFT / ORB.

Every function is pure: ``(rng, height, width, ...) -> uint8 H x W x 3`` (RGB). Texel size is
chosen by the caller (the world maps one texel to ``texel_m`` metres), so patterns are specified
in texels. Nothing repeats: each surface gets its own draw from the seeded generator.
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np
import numpy.typing as npt

U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]

_WORDS = (
    "EXIT",
    "LAB 3",
    "SII",
    "ROVER",
    "B-12",
    "NO.7",
    "KEEP",
    "OUT",
    "2025",
    "TEST",
    "A4",
    "ZONE",
    "DOCK",
    "R&D",
    "PUSH",
    "49",
    "OK",
    "CAM",
    "3D",
    "MAP",
)


def value_noise(rng: np.random.Generator, h: int, w: int, cell: float) -> F32:
    """Smooth noise in [0, 1] with features about ``cell`` texels across."""
    gh, gw = max(2, int(h / cell) + 2), max(2, int(w / cell) + 2)
    grid = rng.random((gh, gw), dtype=np.float32)
    big = cv2.resize(grid, (int(gw * cell), int(gh * cell)), interpolation=cv2.INTER_CUBIC)
    return np.clip(big[:h, :w], 0.0, 1.0)


def fractal(rng: np.random.Generator, h: int, w: int, cells: tuple[float, ...] = (96, 32, 10, 3)) -> F32:
    """Sum of octaves of value noise, normalised to [0, 1]."""
    acc = np.zeros((h, w), np.float32)
    total = 0.0
    for i, c in enumerate(cells):
        amp = 0.6**i
        acc += amp * value_noise(rng, h, w, c)
        total += amp
    out: F32 = acc / np.float32(total)
    return out


def _tint(base: npt.ArrayLike, shade: F32) -> F32:
    b = np.asarray(base, np.float32).reshape(1, 1, 3)
    out: F32 = shade[..., None] * b
    return out


def _finish(img: F32) -> U8:
    return np.clip(img, 0, 255).astype(np.uint8)


def _marks(rng: np.random.Generator, img: U8, n: int, scale: float) -> U8:
    """Overlay random filled / outlined shapes (corners and blobs for feature detectors)."""
    h, w = img.shape[:2]
    for _ in range(n):
        colour = tuple(int(c) for c in rng.integers(0, 256, 3))
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        r = int(max(2, rng.uniform(0.3, 1.0) * scale))
        kind = int(rng.integers(0, 4))
        thick = -1 if rng.random() < 0.5 else int(rng.integers(1, 4))
        if kind == 0:
            cv2.circle(img, (x, y), r, colour, thick, cv2.LINE_AA)
        elif kind == 1:
            cv2.rectangle(img, (x, y), (x + r, y + int(r * rng.uniform(0.4, 1.6))), colour, thick)
        elif kind == 2:
            pts = rng.integers(-r, r, (3, 2)) + np.array([x, y])
            cv2.fillPoly(img, [pts.astype(np.int32)], colour)
        else:
            cv2.line(img, (x, y), (x + int(rng.integers(-r, r)), y + int(rng.integers(-r, r))), colour, 2)
    return img


def _labels(rng: np.random.Generator, img: U8, n: int, scale: float) -> U8:
    h, w = img.shape[:2]
    for _ in range(n):
        word = _WORDS[int(rng.integers(0, len(_WORDS)))]
        size = max(0.4, rng.uniform(0.5, 1.0) * scale / 22.0)
        colour = tuple(int(c) for c in rng.integers(0, 120, 3))
        org = (int(rng.integers(0, max(1, w - 10))), int(rng.integers(10, max(11, h))))
        cv2.putText(img, word, org, cv2.FONT_HERSHEY_SIMPLEX, size, colour, max(1, int(size * 2)), cv2.LINE_AA)
    return img


def plaster(rng: np.random.Generator, h: int, w: int) -> U8:
    base = rng.uniform(150, 230, 3)
    img = _finish(_tint(base, 0.75 + 0.35 * fractal(rng, h, w)))
    # framed pictures: noisy rectangles with a border
    for _ in range(max(1, (h * w) // 250_000)):
        ph, pw = int(rng.uniform(0.1, 0.3) * h) + 8, int(rng.uniform(0.05, 0.2) * w) + 8
        y, x = int(rng.integers(0, max(1, h - ph))), int(rng.integers(0, max(1, w - pw)))
        pic = _finish(_tint(rng.uniform(40, 255, 3), 0.3 + 0.9 * fractal(rng, ph, pw, (24, 8, 3))))
        img[y : y + ph, x : x + pw] = _marks(rng, pic, 6, min(ph, pw) / 3)
        cv2.rectangle(img, (x, y), (x + pw, y + ph), (30, 25, 20), 5)
    img = _marks(rng, img, (h * w) // 6000, 40)
    return _labels(rng, img, max(2, (h * w) // 80_000), 60)


def bricks(rng: np.random.Generator, h: int, w: int) -> U8:
    bh, bw = 22, 50
    noise = fractal(rng, h, w, (40, 8, 2))
    rows = np.arange(h)[:, None] // bh
    cols = (np.arange(w)[None, :] + (rows % 2) * (bw // 2)) // bw
    ids = (rows * 997 + cols) % 4096
    palette = rng.uniform(0.55, 1.0, 4096).astype(np.float32)
    shade = palette[ids] * (0.7 + 0.4 * noise)
    img = _tint(rng.uniform((150, 60, 40), (200, 100, 70)), shade)
    mortar = ((np.arange(h)[:, None] % bh) < 3) | (((np.arange(w)[None, :] + (rows % 2) * (bw // 2)) % bw) < 3)
    img[mortar] = np.array([190, 185, 175], np.float32) * (0.8 + 0.2 * noise[mortar, None])
    return _labels(rng, _marks(rng, _finish(img), (h * w) // 20000, 25), max(1, (h * w) // 150_000), 50)


def wood(rng: np.random.Generator, h: int, w: int) -> U8:
    warp = fractal(rng, h, w, (60, 20))
    y = np.arange(h, dtype=np.float32)[:, None]
    rings = 0.5 + 0.5 * np.sin(y * 0.35 + 18.0 * warp)
    shade = 0.6 + 0.25 * rings + 0.25 * fractal(rng, h, w, (12, 3))
    img = _finish(_tint(rng.uniform((120, 70, 30), (180, 120, 70)), shade))
    # knots, screws, stickers
    return _labels(rng, _marks(rng, img, (h * w) // 9000, 20), max(1, (h * w) // 120_000), 45)


def tiles(rng: np.random.Generator, h: int, w: int, tile: int = 50) -> U8:
    rows = np.arange(h)[:, None] // tile
    cols = np.arange(w)[None, :] // tile
    ids = (rows * 131 + cols) % 8192
    palette = rng.uniform(0.6, 1.0, 8192).astype(np.float32)
    shade = palette[ids] * (0.75 + 0.35 * fractal(rng, h, w, (50, 12, 3)))
    img = _tint(rng.uniform(110, 210, 3), shade)
    grout = ((np.arange(h)[:, None] % tile) < 2) | ((np.arange(w)[None, :] % tile) < 2)
    img[np.broadcast_to(grout, (h, w))] = (60, 60, 60)
    return _marks(rng, _finish(img), (h * w) // 5000, 18)


def carpet(rng: np.random.Generator, h: int, w: int) -> U8:
    shade = 0.5 + 0.3 * fractal(rng, h, w, (80, 20)) + 0.3 * rng.random((h, w), dtype=np.float32)
    img = _finish(_tint(rng.uniform(60, 160, 3), shade))
    return _marks(rng, img, (h * w) // 4000, 30)


def fabric(rng: np.random.Generator, h: int, w: int) -> U8:
    x = np.arange(w, dtype=np.float32)[None, :]
    y = np.arange(h, dtype=np.float32)[:, None]
    plaid = 0.5 + 0.25 * np.sign(np.sin(x / 9.0)) + 0.25 * np.sign(np.sin(y / 13.0))
    shade = 0.55 + 0.3 * plaid + 0.2 * fractal(rng, h, w, (30, 6))
    img = _finish(_tint(rng.uniform(50, 220, 3), shade))
    return _marks(rng, img, (h * w) // 12000, 25)


def metal(rng: np.random.Generator, h: int, w: int) -> U8:
    shade = 0.7 + 0.2 * fractal(rng, h, w, (40, 10, 2))
    img = _finish(_tint(rng.uniform(120, 190, 3), shade))
    for _ in range((h * w) // 3000):
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        dx, dy = rng.normal(0, 25, 2)
        cv2.line(img, (x, y), (x + int(dx), y + int(dy)), tuple(int(c) for c in rng.integers(60, 250, 3)), 1)
    return _labels(rng, _marks(rng, img, (h * w) // 10000, 15), max(1, (h * w) // 60_000), 40)


def solid(rng: np.random.Generator, h: int, w: int, rgb: tuple[int, int, int] = (128, 128, 128)) -> U8:
    shade = 0.85 + 0.15 * fractal(rng, h, w, (8, 2))
    return _finish(_tint(rgb, shade))


def poster(text: str, h: int, w: int) -> U8:
    """A white poster with the text in large black letters and a red frame (paper Fig. 14)."""
    img = np.full((h, w, 3), 245, np.uint8)
    cv2.rectangle(img, (6, 6), (w - 7, h - 7), (200, 20, 20), max(3, w // 80))
    words = text.split()
    lines = [" ".join(words[: len(words) // 2]), " ".join(words[len(words) // 2 :])] if len(words) > 1 else [text]
    for i, line in enumerate(lines):
        scale = 1.0
        (tw, th), _ = cv2.getTextSize(line, cv2.FONT_HERSHEY_DUPLEX, scale, 2)
        scale = 0.8 * w / max(tw, 1)
        scale = min(scale, 0.3 * h / max(th, 1))
        thick = max(2, int(scale * 2.2))
        (tw, th), _ = cv2.getTextSize(line, cv2.FONT_HERSHEY_DUPLEX, scale, thick)
        y = int(h * (0.42 + 0.36 * i)) + th // 2
        cv2.putText(img, line, ((w - tw) // 2, y), cv2.FONT_HERSHEY_DUPLEX, scale, (10, 10, 10), thick, cv2.LINE_AA)
    return img


STYLES: dict[str, Callable[[np.random.Generator, int, int], U8]] = {
    "plaster": plaster,
    "bricks": bricks,
    "wood": wood,
    "tiles": tiles,
    "carpet": carpet,
    "fabric": fabric,
    "metal": metal,
}


def make(style: str, rng: np.random.Generator, h: int, w: int) -> U8:
    """A texture of a named style; raises KeyError for an unknown style."""
    return STYLES[style](rng, max(2, h), max(2, w))
