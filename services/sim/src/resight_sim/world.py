"""The truth sensors: a textured room with dynamic bodies, seen by cameras and ray-cast sensors.

This is the simulator's ground truth and never resight's own renderer. Two camera backends draw
the same picture (``render``; ``RESIGHT_SIM_RENDERER``):

- ``gl`` (default): :mod:`resight_sim.gl`, an OpenGL rasteriser (Mesa's llvmpipe on a CPU), with the
  ray caster's pinhole model, texel choice and shading, pixel for pixel (tested);
- ``raycast``: Open3D's ``RaycastingScene``. The static room (walls, floor, ceiling, furniture,
  clutter, poster) is one scene built once; each dynamic body (a rover, a drone) is its own small
  scene in its body frame, intersected by transforming the rays into the body frame (rigid, so hit
  distances are unchanged), and only for the rays that enter the body's bounding box. Colour comes
  from the hit triangle's texture through the barycentric coordinates Open3D returns (a numba
  kernel); shading is Lambertian under one directional light plus ambient.

``cast_rays`` (ToF, visibility) is always the ray caster, and the ray caster is the cameras'
fallback when no GL context can be made (one warning says why).

Frames: world z up, origin at the rover's start; cameras OpenCV (x right, y down, z forward);
``T_world_camera`` maps camera coordinates to world.
"""

from __future__ import annotations

import logging
import math
import threading
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import open3d as o3d
from resight.geometry import K_of, check_intrinsics, inv_T, rot_z
from resight.v1 import common_pb2

from resight_sim import bodies, conditions, gl, kernels, textures
from resight_sim.meshing import Quad, TextureFn, TriangleTable, box_quads, build_table
from resight_sim.scene import ObjectSpec, SceneSpec, load_scene

log = logging.getLogger(__name__)

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]

CAST_CHUNK = 32768
# One thread per cast: Open3D's thread pool costs ~40 % more CPU per ray here, and CPU per simulated
# second is what the simulator is measured on (the other core belongs to the rest of the stack).
CAST_THREADS = 1
AMBIENT = 0.55
DIFFUSE = 0.45
RENDERERS = ("gl", "raycast")


@dataclass(frozen=True)
class Poster:
    """The poster rectangle: corners seen from the front (top-left, top-right, bottom-right,
    bottom-left), in world coordinates; ``normal`` points into the room."""

    text: str
    corners_m: F64
    center_m: F64
    normal: F64
    size_m: tuple[float, float]

    def sample_points(self, nu: int = 12, nv: int = 7) -> F64:
        """A grid of points on the poster (inset 5 %), (nu*nv, 3), slightly in front of it."""
        tl, tr, _, bl = self.corners_m
        a = np.linspace(0.05, 0.95, nu)
        b = np.linspace(0.05, 0.95, nv)
        A, B = np.meshgrid(a, b)
        pts = tl[None, :] + A.reshape(-1, 1) * (tr - tl)[None, :] + B.reshape(-1, 1) * (bl - tl)[None, :]
        out: F64 = pts + self.normal * 0.002
        return out


@dataclass
class _Body:
    name: str
    scene: o3d.t.geometry.RaycastingScene
    tri_offset: int
    n_tris: int
    normals_body: F64
    lo: F32  # body-frame bounding box (with a 1 mm margin)
    hi: F32
    T_world_body: F64 | None = None


def _tensor(a: npt.NDArray[np.generic]) -> o3d.core.Tensor:
    t: o3d.core.Tensor = o3d.core.Tensor.from_numpy(np.ascontiguousarray(a))
    return t


def _camera_pose(T_world_camera: F64) -> F64:
    T = np.asarray(T_world_camera, np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError("T_world_camera must be a finite 4x4 matrix")
    return T


class World:
    """Static room + dynamic bodies; ``render`` and ``cast_rays`` are the truth sensors.

    ``renderer``: the cameras' backend, "gl" or "raycast"; ``self.renderer`` is the one in use
    ("raycast" when "gl" was asked for but no GL context could be made).

    ``changes`` (:class:`resight_sim.conditions.WorldChanges`): a lamp that lights the room until
    ``apply_changes`` switches it off (and dims and tints the rest), objects that are movable props
    (``prop/<name>``, where the scene put them until ``apply_changes`` moves or removes them), a plain
    mat on the floor. None or all off: the former world exactly."""

    def __init__(
        self, spec: SceneSpec, seed: int = 0, renderer: str = "gl", changes: conditions.WorldChanges | None = None
    ) -> None:
        if renderer not in RENDERERS:
            raise ValueError(f"unknown renderer {renderer!r}: expected one of {', '.join(RENDERERS)}")
        self.spec = spec
        self.seed = seed
        self.bounds_m: tuple[tuple[float, float, float], tuple[float, float, float]] = (
            spec.room_min_m,
            spec.room_max_m,
        )
        light = np.asarray(spec.light_dir, np.float64)
        self._light = light / np.linalg.norm(light)
        self._rng = np.random.default_rng(seed)
        self.changes = changes or conditions.WorldChanges()
        self.changed = False  # apply_changes has run
        quads, self.poster = self._room_quads(spec)
        if self.changes.low_texture_mat:
            self._paint_mat(quads)
        self._floor_quad = next((q for q in quads if q.label == "floor"), None)
        self._floor_contrast: tuple[F32, float, float, float] | None = None
        fur = conditions.FURNITURE[self.changes.furniture]
        self.prop_changes = conditions.movers(self._movable(), fur, seed) if fur is not None else {}
        prop_quads = [q for q in quads if q.label in self.prop_changes]
        quads = [q for q in quads if q.label not in self.prop_changes]
        self._static_quads = quads
        table = build_table(quads)
        self._static_tris = len(table.triangles)
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(_tensor(table.vertices), _tensor(table.triangles))
        self._scene.cast_rays(_tensor(np.zeros((1, 6), np.float32)))  # commit the BVH now
        self._tables: list[TriangleTable] = [table]
        self._shade = self._shade_of(table.normals)
        self._bodies: dict[str, _Body] = {}
        self._dir_cache: dict[tuple[int, int, float, float, float, float], F32] = {}
        self._static_cache: dict[bytes, tuple[F32, npt.NDArray[np.int64], F32]] = {}
        self._version = 0  # counts changes of the triangle tables (a GL scene older than it is rebuilt)
        self._concat()
        self._props: dict[str, F64] = {}  # movable prop → its pose as the scene placed it
        for label in self.prop_changes:
            self._add_prop(label, [q for q in prop_quads if q.label == label])
        self._light_tables: list[tuple[TriangleTable, U8, F32]] = []  # (table, unlit texels, lamp factor)
        lamp = conditions.LIGHTING[self.changes.lighting]
        if lamp is not None:
            self._light_up(lamp, quads, prop_quads)
        self._gl = gl.shared_renderer() if renderer == "gl" else None
        self.renderer = "gl" if self._gl is not None else "raycast"
        self._gl_lock = threading.Lock()
        self._gl_scene: tuple[int, int, weakref.finalize[Any, Any]] | None = None  # (scene id, version, its finalizer)
        log.debug("world: %d static triangles, %.1f M texels", self._static_tris, len(table.texels) / 1e6)

    # --- construction -------------------------------------------------------------------
    @classmethod
    def load(
        cls,
        scene: Path | None = None,
        seed: int = 0,
        renderer: str = "gl",
        changes: conditions.WorldChanges | None = None,
    ) -> World:
        """Build the world of a scene file (None = the default room) with a seed for textures/clutter."""
        return cls(load_scene(scene), seed, renderer, changes)

    def _shade_of(self, normals: F64) -> F32:
        out: F32 = (AMBIENT + DIFFUSE * np.abs(normals @ self._light)).astype(np.float32)
        return out

    def _tex(self, style: str) -> TextureFn:
        rng = self._rng
        return lambda h, w: textures.make(style, rng, h, w)

    def _room_quads(self, spec: SceneSpec) -> tuple[list[Quad], Poster | None]:
        (x0, y0, z0), (x1, y1, z1) = spec.room_min_m, spec.room_max_m
        t = spec.texel_m
        q: list[Quad] = []

        def quad(
            p0: tuple[float, float, float],
            eu: tuple[float, float, float],
            ev: tuple[float, float, float],
            style: str,
            texel: float,
            label: str,
        ) -> None:
            a, b = np.asarray(eu, np.float64), np.asarray(ev, np.float64)
            w = max(2, math.ceil(np.linalg.norm(a) / texel))
            h = max(2, math.ceil(np.linalg.norm(b) / texel))
            q.append(Quad(np.asarray(p0, np.float64), a, b, textures.make(style, self._rng, h, w), label))

        # Walls: texture rows run downwards (ev points down), so text reads upright from inside.
        quad((x0, y0, z1), (0, y1 - y0, 0), (0, 0, z0 - z1), spec.wall_textures["x_min"], t, "wall x_min")
        quad((x1, y1, z1), (0, y0 - y1, 0), (0, 0, z0 - z1), spec.wall_textures["x_max"], t, "wall x_max")
        quad((x1, y0, z1), (x0 - x1, 0, 0), (0, 0, z0 - z1), spec.wall_textures["y_min"], t, "wall y_min")
        quad((x0, y1, z1), (x1 - x0, 0, 0), (0, 0, z0 - z1), spec.wall_textures["y_max"], t, "wall y_max")
        quad((x0, y0, z0), (x1 - x0, 0, 0), (0, y1 - y0, 0), spec.floor_texture, t, "floor")
        quad((x0, y0, z1), (x1 - x0, 0, 0), (0, y1 - y0, 0), spec.ceiling_texture, 3 * t, "ceiling")

        placed: list[ObjectSpec] = list(spec.objects)
        placed += self._clutter(spec)
        self._placed = placed
        for o in placed:
            q += self._object_quads(o, t)
        poster = None
        if spec.poster is not None:
            poster, pq = self._poster(spec)
            q.append(pq)
        return q, poster

    def _clutter(self, spec: SceneSpec) -> list[ObjectSpec]:
        c = spec.clutter
        (x0, y0, _), (x1, y1, _) = spec.room_min_m, spec.room_max_m
        taken = [(o.center_m[0], o.center_m[1], 0.5 * math.hypot(o.size_m[0], o.size_m[1])) for o in spec.objects]
        out: list[ObjectSpec] = []
        styles = ("wood", "metal", "fabric", "carpet", "bricks", "plaster")
        tries = 0
        while len(out) < c.count and tries < 200 * max(1, c.count):
            tries += 1
            s = self._rng.uniform(c.min_size_m, c.max_size_m, 3)
            r = 0.5 * math.hypot(s[0], s[1])
            x = self._rng.uniform(x0 + r + 0.02, x1 - r - 0.02)
            y = self._rng.uniform(y0 + r + 0.02, y1 - r - 0.02)
            if any(bx0 - r <= x <= bx1 + r and by0 - r <= y <= by1 + r for bx0, by0, bx1, by1 in c.keep_out):
                continue
            if any(math.hypot(x - tx, y - ty) < r + tr + 0.05 for tx, ty, tr in taken):
                continue
            taken.append((x, y, r))
            out.append(
                ObjectSpec(
                    name=f"clutter{len(out)}",
                    kind="box",
                    center_m=(x, y),
                    size_m=(float(s[0]), float(s[1]), float(s[2])),
                    yaw_rad=float(self._rng.uniform(-math.pi, math.pi)),
                    texture=styles[int(self._rng.integers(0, len(styles)))],
                )
            )
        return out

    def _object_quads(self, o: ObjectSpec, t: float) -> list[Quad]:
        R = rot_z(o.yaw_rad)
        sx, sy, sz = o.size_m
        cx, cy = o.center_m
        tex = self._tex(o.texture)
        if o.kind == "box":
            return box_quads((cx, cy, o.z_m + sz / 2), o.size_m, R, tex, t, o.z_m > 0, o.name)
        top = 0.04
        q = box_quads((cx, cy, o.z_m + sz - top / 2), (sx, sy, top), R, tex, t, True, o.name)
        leg = 0.05
        for ux in (-1, 1):
            for uy in (-1, 1):
                off = R @ np.array([ux * (sx / 2 - leg), uy * (sy / 2 - leg), 0.0])
                q += box_quads(
                    (cx + off[0], cy + off[1], o.z_m + (sz - top) / 2),
                    (leg, leg, sz - top),
                    R,
                    tex,
                    t,
                    False,
                    o.name,
                )
        return q

    def _poster(self, spec: SceneSpec) -> tuple[Poster, Quad]:
        p = spec.poster
        assert p is not None
        (x0, y0, _), (x1, y1, _) = spec.room_min_m, spec.room_max_m
        w, h = p.size_m
        eps = 0.003
        normal, base = {
            "x_max": ((-1.0, 0.0, 0.0), (x1 - eps, p.along_m, p.height_m)),
            "x_min": ((1.0, 0.0, 0.0), (x0 + eps, p.along_m, p.height_m)),
            "y_max": ((0.0, -1.0, 0.0), (p.along_m, y1 - eps, p.height_m)),
            "y_min": ((0.0, 1.0, 0.0), (p.along_m, y0 + eps, p.height_m)),
        }[p.wall]
        # the viewer faces -normal; its right is forward x up
        right = np.cross(-np.asarray(normal), np.array([0.0, 0.0, 1.0]))
        c = np.asarray(base, np.float64)
        down = np.array([0.0, 0.0, -1.0])
        tl = c - right * w / 2 - down * h / 2
        corners = np.stack([tl, tl + right * w, tl + right * w + down * h, tl + down * h])
        tw = max(64, math.ceil(w / 0.003))
        th = max(32, math.ceil(h / 0.003))
        quad = Quad(tl.copy(), right * w, down * h, textures.poster(p.text, th, tw), "poster")
        return Poster(p.text, corners, c, np.asarray(normal, np.float64), (w, h)), quad

    # --- the world changes (conditions.WorldChanges) -------------------------------------
    def _movable(self) -> list[tuple[str, float, float, float]]:
        """Objects whose centre the rover sees from its start (world origin, heading x), in scene order."""
        out = []
        for o in self._placed:
            x, y = o.center_m
            if 0.3 < math.hypot(x, y) < conditions.MOVABLE_RANGE_M and abs(math.atan2(y, x)) < (
                conditions.MOVABLE_HALF_ANGLE_RAD
            ):
                out.append((o.name, x, y, max(o.size_m[0], o.size_m[1])))
        return out

    def _add_prop(self, label: str, quads: list[Quad]) -> None:
        o = next(o for o in self._placed if o.name == label)
        c = np.array([o.center_m[0], o.center_m[1], 0.0])
        local = [Quad(q.p0 - c, q.eu, q.ev, q.texture, q.label) for q in quads]
        name = f"prop/{label}"
        self.add_body(name, local)
        T = np.eye(4)
        T[:3, 3] = c
        self._props[name] = T
        self.set_body_pose(name, T)

    def prop_names(self) -> list[str]:
        """The movable props (``prop/<object>``)."""
        return list(self._props)

    def _paint_mat(self, quads: list[Quad]) -> None:
        """A plain, nearly featureless mat painted into the floor's texture."""
        floor = next((q for q in quads if q.label == "floor"), None)
        if floor is None:
            return
        h, w = floor.texture.shape[:2]
        x0, y0, x1, y1 = conditions.LOW_TEXTURE_MAT_M
        su, sv = float(np.linalg.norm(floor.eu)) / w, float(np.linalg.norm(floor.ev)) / h
        c0, r0 = int((x0 - floor.p0[0]) / su), int((y0 - floor.p0[1]) / sv)
        c1, r1 = int((x1 - floor.p0[0]) / su), int((y1 - floor.p0[1]) / sv)
        c0, c1, r0, r1 = max(c0, 0), min(c1, w), max(r0, 0), min(r1, h)
        rng = np.random.default_rng([self.seed, 62])
        noise = rng.normal(0.0, conditions.MAT_NOISE_SD, (r1 - r0, c1 - c0, 1))
        tex = floor.texture.copy()
        tex[r0:r1, c0:c1] = np.clip(np.asarray(conditions.MAT_RGB, np.float64) + noise, 0, 255).astype(np.uint8)
        floor.texture = tex

    def floor_contrast(self, x_m: float, y_m: float) -> float:
        """The floor's texture contrast around (x, y): the luma's standard deviation (levels) over a
        0.25 m square (the downward camera's footprint at about half a metre), what the Tello's vision
        positioning needs to hold."""
        if self._floor_quad is None:
            return math.inf
        if self._floor_contrast is None:
            import cv2

            q = self._floor_quad
            luma = (q.texture.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)).astype(np.float32)
            h, w = luma.shape
            su = float(np.linalg.norm(q.eu)) / w
            k = max(3, int(round(0.25 / su)))
            m = cv2.blur(luma, (k, k))
            m2 = cv2.blur(luma * luma, (k, k))
            sd = np.sqrt(np.maximum(m2 - m * m, 0.0)).astype(np.float32)
            step = max(1, int(round(0.05 / su)))
            self._floor_contrast = (np.ascontiguousarray(sd[::step, ::step]), float(q.p0[0]), float(q.p0[1]), su * step)
        grid, gx0, gy0, cell = self._floor_contrast
        i = int(np.clip((y_m - gy0) / cell, 0, grid.shape[0] - 1))
        j = int(np.clip((x_m - gx0) / cell, 0, grid.shape[1] - 1))
        return float(grid[i, j])

    def _light_up(self, light: conditions.Lighting, static: list[Quad], props: list[Quad]) -> None:
        """Bake the lamp's light into the textures of the room and the props (as they were placed)."""

        def factor(quads: list[Quad]) -> F32:
            out = []
            for q in quads:
                h, w = q.texture.shape[:2]
                a, b = np.meshgrid((np.arange(w) + 0.5) / w, (np.arange(h) + 0.5) / h)
                pts = q.p0 + a.reshape(-1, 1) * q.eu + b.reshape(-1, 1) * q.ev
                n = np.cross(q.eu, q.ev)
                n = n / max(float(np.linalg.norm(n)), 1e-12)
                out.append(conditions.lamp_factor(pts, np.broadcast_to(n, pts.shape), light))
            return np.concatenate(out) if out else np.zeros(0, np.float32)

        groups = [(self._tables[0], static)]
        for name in self._props:
            label = name.split("/", 1)[1]
            groups.append((self._tables[self._table_index(name)], [q for q in props if q.label == label]))
        for table, quads in groups:
            f = factor(quads)
            unlit = table.texels.copy()
            self._light_tables.append((table, unlit, f))
        self._set_lamp(True)

    def _table_index(self, body: str) -> int:
        return 1 + list(self._bodies).index(body)

    def _set_lamp(self, on: bool) -> None:
        light = conditions.LIGHTING[self.changes.lighting]
        assert light is not None
        for table, unlit, f in self._light_tables:
            if on:
                lit = unlit.astype(np.float32) * (1.0 + f)[:, None]
            else:
                lit = unlit.astype(np.float32) * (light.brightness * np.asarray(light.tint_rgb, np.float32))[None, :]
            table.texels[:] = np.clip(lit + 0.5, 0, 255).astype(np.uint8)
        self._concat()

    def apply_changes(self) -> None:
        """The world as the drone finds it: the lamp off (the room dimmer and tinted), the props moved
        or gone (``prop_changes``). Idempotent; ``revert_changes`` puts the mapped world back."""
        if self.changed:
            return
        self.changed = True
        if self._light_tables:
            self._set_lamp(False)
        for name, T0 in self._props.items():
            ch = self.prop_changes[name.split("/", 1)[1]]
            if ch is None:
                self.set_body_pose(name, None)
                continue
            dx, dy, dyaw = ch
            T = np.eye(4)
            T[:3, :3] = rot_z(dyaw)
            T[:3, 3] = T0[:3, 3] + (dx, dy, 0.0)
            self.set_body_pose(name, T)

    def revert_changes(self) -> None:
        """The world as the rover mapped it (the lamp on, the props where the scene put them)."""
        if not self.changed:
            return
        self.changed = False
        if self._light_tables:
            self._set_lamp(True)
        for name, T0 in self._props.items():
            self.set_body_pose(name, T0)

    # --- dynamic bodies ---------------------------------------------------------------
    def add_body(self, name: str, quads: list[Quad]) -> None:
        """Register a dynamic body (its quads in its body frame); hidden until ``set_body_pose``."""
        if name in self._bodies:
            raise ValueError(f"body {name!r} already exists")
        base = sum(len(tb.texels) for tb in self._tables)
        table = build_table(quads, texel_base=base)
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(_tensor(table.vertices), _tensor(table.triangles))
        scene.cast_rays(_tensor(np.zeros((1, 6), np.float32)))  # commit the BVH now
        offset = sum(len(tb.triangles) for tb in self._tables)
        self._tables.append(table)
        lo = (table.vertices.min(axis=0) - 1e-3).astype(np.float32)
        hi = (table.vertices.max(axis=0) + 1e-3).astype(np.float32)
        self._bodies[name] = _Body(name, scene, offset, len(table.triangles), table.normals, lo, hi)
        self._shade = np.concatenate([self._shade, self._shade_of(table.normals)])
        self._concat()

    def _ensure_body(self, name: str) -> _Body:
        if name not in self._bodies:
            kind = name.split("/", 1)[0]
            rng = np.random.default_rng([self.seed, len(self._bodies) + 1])
            if kind == "rover":
                self.add_body(name, bodies.rover_quads(rng, self.spec.texel_m))
            elif kind == "drone":
                self.add_body(name, bodies.drone_quads(rng, self.spec.texel_m))
            else:
                raise ValueError(f"unknown body {name!r}: expected 'rover/<id>' or 'drone/<id>'")
        return self._bodies[name]

    def set_body_pose(self, name: str, T_world_body: F64 | None) -> None:
        """Place a dynamic body ("rover/0", "drone/0", ...; created on first use); None hides it."""
        b = self._ensure_body(name)
        if T_world_body is None:
            b.T_world_body = None
            return
        T = np.asarray(T_world_body, np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"pose of {name!r} must be a finite 4x4 matrix")
        b.T_world_body = T.copy()

    def body_names(self) -> list[str]:
        return list(self._bodies)

    def body_poses(self) -> dict[str, F64 | None]:
        """A snapshot of every body's pose (None = hidden); pass it to ``render`` to render that
        instant from another thread while the simulation steps on."""
        return {n: (None if b.T_world_body is None else b.T_world_body.copy()) for n, b in self._bodies.items()}

    def _shade_for(self, poses: dict[str, F64 | None]) -> F32:
        shade = self._shade.copy()
        for name, T in poses.items():
            b = self._bodies[name]
            if T is not None:
                shade[b.tri_offset : b.tri_offset + b.n_tris] = self._shade_of(b.normals_body @ T[:3, :3].T)
        return shade

    def _concat(self) -> None:
        ts = self._tables
        self._tex_offset = np.concatenate([t.tex_offset for t in ts])
        self._tex_w = np.concatenate([t.tex_w for t in ts])
        self._tex_h = np.concatenate([t.tex_h for t in ts])
        # (T, 6): a0x, a0y, dux, duy, dvx, dvy
        self._affine = np.concatenate([np.concatenate([t.a0, t.du, t.dv], axis=1) for t in ts]).astype(np.float32)
        self._texels = np.concatenate([t.texels for t in ts])
        self._version += 1

    # --- ray casting ------------------------------------------------------------------
    def _cast_static(self, rays: F32) -> tuple[F32, npt.NDArray[np.int64], F32]:
        n = len(rays)
        t: F32 = np.empty(n, np.float32)
        pid = np.empty(n, np.int64)
        uv: F32 = np.empty((n, 2), np.float32)
        # Open3D holds the GIL while it casts: cast in chunks of a few ms so the simulation's
        # other threads (physics, truth, protocols) keep running during a frame.
        for a in range(0, n, CAST_CHUNK):
            out = self._scene.cast_rays(o3d.core.Tensor.from_numpy(rays[a : a + CAST_CHUNK]), nthreads=CAST_THREADS)
            t[a : a + CAST_CHUNK] = out["t_hit"].numpy()
            pid[a : a + CAST_CHUNK] = out["primitive_ids"].numpy()
            uv[a : a + CAST_CHUNK] = out["primitive_uvs"].numpy()
        return t, pid, uv

    def _cast(
        self,
        rays: F32,
        exclude: tuple[str, ...],
        poses: dict[str, F64 | None],
        static_key: bytes | None = None,
    ) -> tuple[F32, npt.NDArray[np.int64], F32, npt.NDArray[np.int16]]:
        """Nearest hit of rays (N x 6: origin, direction) over the static room and the visible bodies.

        ``static_key`` names the ray set (camera pose + intrinsics): the static room's hits for it
        are cached, so a camera that has not moved only casts the rays that may hit a body (exact:
        the room never moves). Returns (t, triangle id or -1, barycentric uv, body index or -1)."""
        cached = self._static_cache.get(static_key) if static_key is not None else None
        if cached is not None:
            t, pid, uv = cached[0].copy(), cached[1].copy(), cached[2].copy()
        else:
            t, pid, uv = self._cast_static(rays)
            if static_key is not None:
                if len(self._static_cache) >= 4:
                    self._static_cache.pop(next(iter(self._static_cache)))
                self._static_cache[static_key] = (t.copy(), pid.copy(), uv.copy())
        origins, dirs = rays[:, :3], rays[:, 3:]
        which = np.full(len(t), -1, np.int16)
        mask = np.empty(len(t), np.bool_)
        for k, b in enumerate(self._bodies.values()):
            T = poses.get(b.name)
            if T is None or b.name in exclude:
                continue
            R = np.ascontiguousarray(T[:3, :3], dtype=np.float32)
            tb = np.ascontiguousarray(T[:3, 3], dtype=np.float32)
            # exact culling: only rays entering the body's box before they hit the room
            kernels.rays_hitting_box(origins, dirs, R, tb, b.lo, b.hi, t, mask)
            idx = np.flatnonzero(mask)
            if len(idx) == 0:
                continue
            o_b = (origins[idx] - tb) @ R  # R^T (o - t) for row vectors
            d_b = dirs[idx] @ R
            ob = b.scene.cast_rays(
                _tensor(np.concatenate([o_b, d_b], axis=1).astype(np.float32)), nthreads=CAST_THREADS
            )
            t_b = ob["t_hit"].numpy()
            closer = t_b < t[idx]
            if not np.any(closer):
                continue
            s = idx[closer]
            t[s] = t_b[closer]
            pid[s] = ob["primitive_ids"].numpy().astype(np.int64)[closer] + b.tri_offset
            uv[s] = ob["primitive_uvs"].numpy()[closer]
            which[s] = k
        pid[~np.isfinite(t)] = -1
        return t, pid, uv, which

    def cast_rays(self, origins: npt.ArrayLike, directions: npt.ArrayLike, exclude: tuple[str, ...] = ()) -> F64:
        """Distance (m) along each unit direction to the first surface; inf = no hit."""
        d, _ = self.cast_rays_bodies(origins, directions, exclude)
        return d

    def cast_rays_bodies(
        self, origins: npt.ArrayLike, directions: npt.ArrayLike, exclude: tuple[str, ...] = ()
    ) -> tuple[F64, list[str]]:
        """Like ``cast_rays`` plus, per ray, the name of the body hit ("" = the static room or nothing)."""
        o = np.asarray(origins, np.float32).reshape(-1, 3)
        d = np.asarray(directions, np.float32).reshape(-1, 3)
        if len(o) != len(d):
            raise ValueError(f"{len(o)} origins but {len(d)} directions")
        t, _, _, which = self._cast(np.ascontiguousarray(np.concatenate([o, d], axis=1)), exclude, self.body_poses())
        names = list(self._bodies)
        return t.astype(np.float64), [names[k] if k >= 0 else "" for k in which]

    @staticmethod
    def _intr_key(intr: common_pb2.CameraIntrinsics) -> tuple[int, int, float, float, float, float]:
        return (intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy)

    def _dirs(self, intr: common_pb2.CameraIntrinsics) -> F32:
        key = self._intr_key(intr)
        d = self._dir_cache.get(key)
        if d is None:
            check_intrinsics(intr)
            u, v = np.meshgrid(np.arange(intr.width, dtype=np.float32), np.arange(intr.height, dtype=np.float32))
            d = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1)
            d = np.ascontiguousarray(d.reshape(-1, 3), dtype=np.float32)
            if len(self._dir_cache) > 8:
                self._dir_cache.clear()
            self._dir_cache[key] = d
        return d

    def render(
        self,
        T_world_camera: F64,
        intr: common_pb2.CameraIntrinsics,
        exclude: tuple[str, ...] = (),
        poses: dict[str, F64 | None] | None = None,
    ) -> tuple[U8, F32]:
        """Noise-free colour (H x W x 3 uint8) and z-depth (H x W float32 metres, 0 = no hit).

        ``poses`` (from ``body_poses()``) renders the bodies where they were at that snapshot,
        so a render may run in another thread while the world moves on; default: now.
        ``exclude`` hides bodies by name."""
        if self._gl is not None:
            return self.render_gl(T_world_camera, intr, exclude, poses)
        return self.render_raycast(T_world_camera, intr, exclude, poses)

    def render_rgb(
        self,
        T_world_camera: F64,
        intr: common_pb2.CameraIntrinsics,
        exclude: tuple[str, ...] = (),
        poses: dict[str, F64 | None] | None = None,
    ) -> U8:
        """The colour of ``render`` alone (the GL backend then writes and reads no depth)."""
        if self._gl is not None:
            return self._render_gl(T_world_camera, intr, exclude, poses, "rgb")[0]
        return self.render_raycast(T_world_camera, intr, exclude, poses)[0]

    def render_i420(
        self,
        T_world_camera: F64,
        intr: common_pb2.CameraIntrinsics,
        exclude: tuple[str, ...] = (),
        poses: dict[str, F64 | None] | None = None,
    ) -> U8:
        """The colour of ``render`` as YUV 4:2:0 planes, ready for a video encoder: Y (H x W), then U
        and V (H/2 x W/2 each) in one (3H/2) x W array (``gl.i420_of``: BT.601, limited range; the GL
        backend converts as it draws, the ray caster's image is converted on the CPU)."""
        if self._gl is not None:
            return self._render_gl(T_world_camera, intr, exclude, poses, "i420")[0]
        return self._render_i420_raycast(T_world_camera, intr, exclude, poses)

    def _render_i420_raycast(
        self,
        T_world_camera: F64,
        intr: common_pb2.CameraIntrinsics,
        exclude: tuple[str, ...] = (),
        poses: dict[str, F64 | None] | None = None,
    ) -> U8:
        return gl.i420_of(self.render_raycast(T_world_camera, intr, exclude, poses)[0])

    def render_gl(
        self,
        T_world_camera: F64,
        intr: common_pb2.CameraIntrinsics,
        exclude: tuple[str, ...] = (),
        poses: dict[str, F64 | None] | None = None,
    ) -> tuple[U8, F32]:
        """``render`` with the GL rasteriser; GlUnavailable when this world has no GL context."""
        rgb, depth = self._render_gl(T_world_camera, intr, exclude, poses, "rgbd")
        assert depth is not None
        return rgb, depth

    def _render_gl(
        self,
        T_world_camera: F64,
        intr: common_pb2.CameraIntrinsics,
        exclude: tuple[str, ...],
        poses: dict[str, F64 | None] | None,
        mode: str,
    ) -> tuple[U8, F32 | None]:
        if self._gl is None:
            raise gl.GlUnavailable("this world renders with the ray caster (no GL context)")
        poses = self.body_poses() if poses is None else poses
        T = _camera_pose(T_world_camera)
        check_intrinsics(intr)
        scene = self._gl_scene_id()
        T_camera_world = inv_T(T)
        draws = []  # bodies first, the room last (nearest first: llvmpipe does not shade what is hidden)
        for name, b in self._bodies.items():
            Tb = poses.get(name)
            if Tb is None or name in exclude:
                continue
            shade = self._shade_of(b.normals_body @ Tb[:3, :3].T)
            draws.append(gl.Draw(name, T_camera_world @ Tb, shade))
        draws.append(gl.Draw("", T_camera_world))
        return self._gl.render(scene, gl.projection(intr), draws, intr.width, intr.height, mode)

    def _gl_scene_id(self) -> int:
        """This world's scene in the GL context, uploaded on first use and again after ``add_body``."""
        assert self._gl is not None
        with self._gl_lock:
            if self._gl_scene is not None and self._gl_scene[1] == self._version:
                return self._gl_scene[0]
            if self._gl_scene is not None:
                self._gl_scene[2]()  # drop the old one now
            version = self._version
            sid = self._gl.add_scene(self._texels, self._gl_parts())
            self._gl_scene = (sid, version, weakref.finalize(self, self._gl.drop_scene, sid))
            self._gl_scene[2].atexit = False
            return sid

    def _gl_parts(self) -> list[gl.MeshPart]:
        """The room and each body, for the rasteriser."""
        parts = []
        named = [("", 0)] + [(b.name, b.tri_offset) for b in self._bodies.values()]  # tables[1:] are the bodies'
        for (name, s0), table in zip(named, self._tables, strict=True):
            tri = table.vertices[table.triangles]  # (T, 3 corners, 3)
            n = len(tri)
            # texel coordinates at barycentric (0, 0), (1, 0), (0, 1): the triangle's corners 0, 1, 2
            tc = np.stack([table.a0, table.a0 + table.du, table.a0 + table.dv], axis=1)
            tex = np.stack([table.tex_offset, table.tex_w, table.tex_h], axis=1).astype(np.int32)
            parts.append(
                gl.MeshPart(
                    name=name,
                    positions=np.ascontiguousarray(tri.reshape(-1, 3), np.float32),
                    texcoords=np.ascontiguousarray(tc.reshape(-1, 2), np.float32),
                    tex=np.ascontiguousarray(np.repeat(tex, 3, axis=0)),
                    shade=np.ascontiguousarray(self._shade[s0 : s0 + n]),
                )
            )
        return parts

    def render_raycast(
        self,
        T_world_camera: F64,
        intr: common_pb2.CameraIntrinsics,
        exclude: tuple[str, ...] = (),
        poses: dict[str, F64 | None] | None = None,
    ) -> tuple[U8, F32]:
        """``render`` with the ray caster (the reference the rasteriser is tested against)."""
        poses = self.body_poses() if poses is None else poses
        T = _camera_pose(T_world_camera)
        dirs_c = self._dirs(intr)
        rays = np.empty((len(dirs_c), 6), np.float32)
        # ray directions in world, z_cam component 1 (so t_hit is the z-depth)
        kernels.make_rays(dirs_c, np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]), rays)
        key = T.tobytes() + bytes(str(self._intr_key(intr)), "ascii")
        t, pid, uv, _ = self._cast(rays, exclude, poses, static_key=key)
        h, w = intr.height, intr.width
        rgb = np.empty((h * w, 3), np.uint8)
        depth = np.empty(h * w, np.float32)
        kernels.colorize(
            t,
            pid,
            uv,
            self._affine,
            self._tex_w,
            self._tex_h,
            self._tex_offset,
            self._texels,
            self._shade_for(poses),
            rgb,
            depth,
        )
        return rgb.reshape(h, w, 3), depth.reshape(h, w)

    # --- helpers for tests, benchmarks and evaluation ---------------------------------
    def visible_fraction(
        self,
        points_m: npt.ArrayLike,
        T_world_camera: F64,
        intr: common_pb2.CameraIntrinsics,
        tol_m: float = 0.02,
    ) -> float:
        """Fraction of world points inside the image and not occluded from the camera."""
        P = np.asarray(points_m, np.float64).reshape(-1, 3)
        Tcw = inv_T(np.asarray(T_world_camera, np.float64))
        pc = P @ Tcw[:3, :3].T + Tcw[:3, 3]
        K = K_of(intr)
        front = pc[:, 2] > 1e-3
        uv = (pc @ K.T)[:, :2] / np.maximum(pc[:, 2:3], 1e-9)
        inside = (
            front & (uv[:, 0] >= 0) & (uv[:, 0] <= intr.width - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= intr.height - 1)
        )
        if not np.any(inside):
            return 0.0
        o = np.asarray(T_world_camera, np.float64)[:3, 3]
        vec = P[inside] - o
        dist = np.linalg.norm(vec, axis=1)
        hit = self.cast_rays(np.broadcast_to(o, vec.shape), vec / dist[:, None])
        return float(np.count_nonzero(hit >= dist - tol_m)) / len(P)

    def mesh(self, cell_m: float = 0.05) -> o3d.geometry.TriangleMesh:
        """The static world as a vertex-coloured triangle mesh (every quad subdivided into cells of
        at most ``cell_m``, vertex colours sampled from the textures, shading baked in)."""
        verts: list[F64] = []
        cols: list[F64] = []
        tris: list[npt.NDArray[np.int64]] = []
        n0 = 0
        for q in self._static_quads:
            nu = max(1, math.ceil(np.linalg.norm(q.eu) / cell_m))
            nv = max(1, math.ceil(np.linalg.norm(q.ev) / cell_m))
            a, b = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1))
            pts = q.p0 + a.reshape(-1, 1) * q.eu + b.reshape(-1, 1) * q.ev
            th, tw = q.texture.shape[:2]
            xi = np.clip((a.reshape(-1) * tw).astype(int), 0, tw - 1)
            yi = np.clip((b.reshape(-1) * th).astype(int), 0, th - 1)
            n = np.cross(q.eu, q.ev)
            n = n / max(float(np.linalg.norm(n)), 1e-12)
            shade = AMBIENT + DIFFUSE * abs(float(n @ self._light))
            cols.append(q.texture[yi, xi].astype(np.float64) / 255.0 * shade)
            verts.append(pts)
            idx = np.arange((nu + 1) * (nv + 1)).reshape(nv + 1, nu + 1) + n0
            c00, c01, c10, c11 = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
            tris.append(np.stack([c00, c01, c11], -1).reshape(-1, 3))
            tris.append(np.stack([c00, c11, c10], -1).reshape(-1, 3))
            n0 += (nu + 1) * (nv + 1)
        m = o3d.geometry.TriangleMesh()
        m.vertices = o3d.utility.Vector3dVector(np.concatenate(verts))
        m.vertex_colors = o3d.utility.Vector3dVector(np.clip(np.concatenate(cols), 0, 1))
        m.triangles = o3d.utility.Vector3iVector(np.concatenate(tris).astype(np.int32))
        m.compute_vertex_normals()
        return m
