"""Textured quads and boxes, and the per-triangle texture tables the ray caster colours with.

A quad is ``p0 + a·eu + b·ev`` for a, b in [0, 1] with its own texture (texture column along eu,
row along ev). Each quad becomes two triangles; the texel of a hit is an affine function of the
barycentric coordinates Open3D's ``RaycastingScene`` returns (point = (1-u-v)·v0 + u·v1 + v·v2).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]

TextureFn = Callable[[int, int], U8]  # (height, width) -> texture


@dataclass
class Quad:
    p0: F64
    eu: F64
    ev: F64
    texture: U8
    label: str = ""


def box_quads(
    center: npt.ArrayLike,
    size: npt.ArrayLike,
    R: F64,
    tex: TextureFn,
    texel_m: float,
    bottom: bool = False,
    label: str = "",
) -> list[Quad]:
    """The faces of a box (centre, full size along its own axes, rotation R) as textured quads."""
    c = np.asarray(center, np.float64)
    sx, sy, sz = (float(v) for v in np.asarray(size, np.float64))
    ax, ay, az = R[:, 0] * sx, R[:, 1] * sy, R[:, 2] * sz
    corner = c - (ax + ay + az) / 2
    faces = [
        (corner + az, ax, ay),  # top
        (corner, ax, az),  # -y side
        (corner + ay, ax, az),  # +y side
        (corner, ay, az),  # -x side
        (corner + ax, ay, az),  # +x side
    ]
    if bottom:
        faces.append((corner, ax, ay))
    out = []
    for p0, eu, ev in faces:
        w = max(2, math.ceil(np.linalg.norm(eu) / texel_m))
        h = max(2, math.ceil(np.linalg.norm(ev) / texel_m))
        out.append(Quad(p0.copy(), eu.copy(), ev.copy(), tex(h, w), label))
    return out


@dataclass
class TriangleTable:
    """Vertices, triangles and the colour lookup of a set of quads."""

    vertices: F32  # (V, 3)
    triangles: npt.NDArray[np.uint32]  # (T, 3)
    normals: F64  # (T, 3) unit
    tex_offset: npt.NDArray[np.int64]  # (T,) start of the triangle's texture in the texel array
    tex_w: npt.NDArray[np.int64]
    tex_h: npt.NDArray[np.int64]
    a0: F32  # (T, 2) texel (x, y) at v0
    du: F32  # (T, 2) texel change per barycentric u
    dv: F32  # (T, 2) texel change per barycentric v
    texels: U8  # (N, 3) every texture, flattened


def build_table(quads: list[Quad], texel_base: int = 0) -> TriangleTable:
    """Triangles and texture tables of quads; texel offsets start at ``texel_base``."""
    verts: list[F64] = []
    tris: list[tuple[int, int, int]] = []
    normals: list[F64] = []
    off: list[int] = []
    tw: list[int] = []
    th: list[int] = []
    a0: list[tuple[float, float]] = []
    du: list[tuple[float, float]] = []
    dv: list[tuple[float, float]] = []
    texels: list[U8] = []
    cursor = texel_base
    for q in quads:
        h, w = q.texture.shape[:2]
        base = len(verts)
        verts += [q.p0, q.p0 + q.eu, q.p0 + q.eu + q.ev, q.p0 + q.ev]
        n = np.cross(q.eu, q.ev)
        n = n / max(float(np.linalg.norm(n)), 1e-12)
        # texel coordinates (x along eu, y along ev) of the 4 corners
        c = [(0.0, 0.0), (float(w), 0.0), (float(w), float(h)), (0.0, float(h))]
        for i0, i1, i2 in ((0, 1, 2), (0, 2, 3)):
            tris.append((base + i0, base + i1, base + i2))
            normals.append(n)
            off.append(cursor)
            tw.append(w)
            th.append(h)
            a0.append(c[i0])
            du.append((c[i1][0] - c[i0][0], c[i1][1] - c[i0][1]))
            dv.append((c[i2][0] - c[i0][0], c[i2][1] - c[i0][1]))
        texels.append(np.ascontiguousarray(q.texture.reshape(-1, 3)))
        cursor += h * w
    return TriangleTable(
        vertices=np.asarray(verts, np.float32).reshape(-1, 3),
        triangles=np.asarray(tris, np.uint32).reshape(-1, 3),
        normals=np.asarray(normals, np.float64).reshape(-1, 3),
        tex_offset=np.asarray(off, np.int64),
        tex_w=np.asarray(tw, np.int64),
        tex_h=np.asarray(th, np.int64),
        a0=np.asarray(a0, np.float32).reshape(-1, 2),
        du=np.asarray(du, np.float32).reshape(-1, 2),
        dv=np.asarray(dv, np.float32).reshape(-1, 2),
        texels=np.concatenate(texels) if texels else np.zeros((0, 3), np.uint8),
    )
