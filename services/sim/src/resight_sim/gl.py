"""The cameras' rasteriser: the world's textured triangles drawn with OpenGL (moderngl on a
headless EGL context; on a machine without a GPU that is Mesa's llvmpipe, on the CPU).

It draws the ray caster's picture (``World.render_raycast``), not an approximation of it:

- Pinhole: pixel (u, v) (integer indices) looks along ((u - cx)/fx, (v - cy)/fy, 1). GL samples
  pixel centres at half-integer window coordinates, so :func:`projection` moves the principal
  point by half a pixel; it also maps v = 0 to GL's bottom row, the first row ``glReadPixels``
  returns, so the image comes back top row first. Near plane 1 cm (anything closer is clipped),
  no far plane; no face culling (rays hit both sides).
- Depth: the camera z of the nearest surface written to an R32F attachment (0 = nothing hit),
  never un-projected from the depth buffer.
- Colour: the texel the numba kernel picks. The per-triangle affine map from barycentric (u, v)
  to texel coordinates is evaluated at the corners, (0, 0), (1, 0), (0, 1) (Open3D's u weighs
  the triangle's second vertex, v its third), and interpolated (perspective-correct: the same
  barycentrics); the fragment shader truncates, clamps to the triangle's texture and reads
  texel ``offset + y * w + x`` of the one texel array (a shader storage buffer of packed RGBA:
  on llvmpipe a third cheaper than ``texelFetch`` of a texture).
  Then ``min(255, int(texel * shade))`` in float32, as the kernel does, written as integers (an
  RGBA8UI attachment: no unorm conversion, and ~10 % cheaper than one), with the shade uploaded
  per triangle (a body's computed from its rotated normals for every frame, on the CPU, by the
  same code as the ray caster's).

Video: the drone camera's frames go to an H.264 encoder, which wants YUV 4:2:0. In mode ``"i420"``
the fragment shader writes each pixel's Y, U, V (BT.601, limited range, as FFmpeg's swscale) in
place of its RGB, and a numba kernel keeps Y and averages each 2 x 2 block's U and V
(:func:`i420_of` is the same on the CPU): cheaper than an RGB read back and converted by swscale.

Threads: a GL context is current in one thread. :class:`GlRenderer` owns one thread that creates
the context and makes every GL call; :meth:`GlRenderer.render` posts a request and waits for it
(waiting releases the GIL). The frame is finished and read back by ``glReadPixels`` called
through ctypes, which releases the GIL while llvmpipe rasterises, so the simulation's physics and
protocol threads keep running during a frame.
"""

from __future__ import annotations

import atexit
import ctypes
import ctypes.util
import itertools
import logging
import math
import os
import queue
import threading
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any, TypeVar

import moderngl
import numpy as np
import numpy.typing as npt
from resight.v1 import common_pb2

from resight_sim import kernels

log = logging.getLogger(__name__)

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
I32 = npt.NDArray[np.int32]
U8 = npt.NDArray[np.uint8]
T = TypeVar("T")

NEAR_M = 0.01
# llvmpipe's rasteriser threads: 0 = the render thread rasterises the frame itself (inside glReadPixels,
# the GIL released). CPU time is what the simulator is measured on: on 2 cores 0 costs ~5 % less than
# 1 or 2 (the README's measurement), and a frame's latency is the same as with 1. LP_NUM_THREADS set
# by the user wins.
LP_THREADS = 0

_GL_RGB_INTEGER = 0x8D98
_GL_RED = 0x1903
_GL_RGBA_INTEGER = 0x8D99
_GL_COLOR = 0x1800
_GL_DEPTH = 0x1801
_GL_UNSIGNED_BYTE = 0x1401
_GL_FLOAT = 0x1406
_GL_COLOR_ATTACHMENT0 = 0x8CE0
_GL_PACK_ALIGNMENT = 0x0D05
_GL_DEPTH_COMPONENT = 0x1902

_VERTEX = """
#version 430
uniform mat4 P;  // camera -> clip
uniform mat4 M;  // model -> camera (OpenCV: x right, y down, z forward)
in vec3 pos;
in vec2 tc;      // texel coordinates (x along the quad's eu, y along ev)
in ivec3 tex;    // the triangle's texture: offset in the texel array, width, height
in float shade;
out vec2 v_tc;
out float v_z;
flat out ivec3 v_tex;
flat out float v_shade;
void main() {
    vec4 pc = M * vec4(pos, 1.0);
    v_z = pc.z;
    v_tc = tc;
    v_tex = tex;
    v_shade = shade;
    gl_Position = P * pc;
}
"""

_FRAGMENT = """
#version 430
layout(std430, binding = 0) readonly buffer Texels { uint texels[]; };  // r | g << 8 | b << 16
in vec2 v_tc;
in float v_z;
flat in ivec3 v_tex;
flat in float v_shade;
layout(location = 0) out uvec4 color;
#ifdef WITH_DEPTH
layout(location = 1) out float depth;
#endif
void main() {
    int w = v_tex.y;
    int x = clamp(int(v_tc.x), 0, w - 1);  // int() truncates towards zero, as the kernel's int()
    int y = clamp(int(v_tc.y), 0, v_tex.z - 1);
    int k = v_tex.x + y * w + x;
    uint t = texels[k];
    vec3 c = vec3(float(t & 255u), float((t >> 8) & 255u), float((t >> 16) & 255u));
    uvec3 q = uvec3(min(c * v_shade, 255.0));  // uint() truncates, as int() does (c * shade >= 0)
#ifdef WITH_YUV
    vec3 f = vec3(q);
    color = uvec4(uint(dot(f, Y_RGB) + Y0), uint(dot(f, U_RGB) + C0), uint(dot(f, V_RGB) + C0), 255u);
#else
    color = uvec4(q, 255u);
#endif
#ifdef WITH_DEPTH
    depth = v_z;
#endif
}
"""

# BT.601, limited range (FFmpeg swscale's default for RGB -> yuv420p); + 0.5 rounds to nearest
Y_RGB = (65.481 / 255, 128.553 / 255, 24.966 / 255)
U_RGB = (-37.797 / 255, -74.203 / 255, 112.0 / 255)
V_RGB = (112.0 / 255, -93.786 / 255, -18.214 / 255)
Y0, C0 = 16.5, 128.5
MODES = ("rgbd", "rgb", "i420")


def _constants(src: str) -> str:
    for name, vec in (("Y_RGB", Y_RGB), ("U_RGB", U_RGB), ("V_RGB", V_RGB)):
        src = src.replace(name, "vec3(" + ", ".join(f"{x:.9f}" for x in vec) + ")")
    return src.replace("Y0", f"{Y0:.1f}").replace("C0", f"{C0:.1f}")


def yuv_of(rgb: U8) -> U8:
    """Each pixel's Y, U, V (H x W x 3) as the ``"i420"`` mode's shader computes them (float32, rounded)."""
    c = rgb.astype(np.float32)
    out = np.empty(rgb.shape, np.uint8)
    for k, (vec, off) in enumerate(((Y_RGB, Y0), (U_RGB, C0), (V_RGB, C0))):
        out[..., k] = (c @ np.asarray(vec, np.float32) + np.float32(off)).astype(np.uint8)
    return out


def i420_of(rgb: U8) -> U8:
    """The planes the ``"i420"`` mode returns (Y, then U, then V: (3H/2) x W) from an RGB image of even
    size, on the CPU (the ray caster's video frames): ``yuv_of``, then ``kernels.i420_planes``."""
    h, w = rgb.shape[:2]
    if h % 2 or w % 2:
        raise ValueError(f"YUV 4:2:0 needs an even image size, got {w}x{h}")
    out = np.empty((h * 3 // 2, w), np.uint8)
    kernels.i420_planes(yuv_of(rgb), out)
    return out


class GlUnavailable(RuntimeError):
    """No OpenGL context could be made (no EGL library, no Mesa driver, ...)."""


def projection(intr: common_pb2.CameraIntrinsics, near_m: float = NEAR_M) -> F64:
    """Camera (OpenCV) to clip coordinates: window x = fx X/Z + cx + 1/2 (pixel u's centre is at
    u + 1/2), window y likewise from v (v = 0 in GL's bottom row, the first one read back), window
    depth 1 - near/Z (far plane at infinity)."""
    W, H = intr.width, intr.height
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * intr.fx / W
    P[0, 2] = 2.0 * (intr.cx + 0.5) / W - 1.0
    P[1, 1] = 2.0 * intr.fy / H
    P[1, 2] = 2.0 * (intr.cy + 0.5) / H - 1.0
    P[2, 2] = 1.0
    P[2, 3] = -2.0 * near_m
    P[3, 2] = 1.0
    return P


@dataclass(frozen=True)
class MeshPart:
    """Triangles that move together: the static room (``name`` "") or one body, three corners a
    triangle (no shared vertices: every attribute is the triangle's)."""

    name: str
    positions: F32  # (3T, 3) world (room) or body frame
    texcoords: F32  # (3T, 2) texel coordinates at the corners
    tex: I32  # (3T, 3) texel-array offset, width, height of the triangle's texture
    shade: F32  # (T,) Lambert shade (a body's is replaced every frame)


@dataclass(frozen=True)
class Draw:
    """One part in one frame: ``M`` model -> camera; ``shade`` per triangle (None = the part's last
    one: the room's never changes)."""

    name: str
    M: F64
    shade: F32 | None = None


def packed_texels(texels: U8) -> npt.NDArray[np.uint32]:
    """The texel array (N, 3) as one uint32 a texel, r | g << 8 | b << 16."""
    out = np.zeros((max(1, len(texels)), 4), np.uint8)
    out[: len(texels), :3] = texels
    return out.view("<u4").reshape(-1)


@dataclass(frozen=True)
class RoomCache:
    """The room alone from one view (``key``: the projection and the room's model matrix): colour, camera
    z and the depth buffer (window depth) as the full draw leaves them where no body is in front."""

    key: bytes
    rgb: U8
    z: F32
    d: F32


def screen_rect(boxes: list[tuple[tuple[F32, F32], F64]], P: F64, w: int, h: int) -> tuple[int, int, int, int] | None:
    """The window rectangle (x, y, width, height; y = image row) that holds every pixel the boxes (each
    (lo, hi) in its model frame, with its model -> camera matrix) can draw, a pixel of margin round it;
    the whole window when a box reaches the near plane; None when none can draw a pixel."""
    x0 = y0 = math.inf
    x1 = y1 = -math.inf
    for (lo, hi), M in boxes:
        corners = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        pc = corners @ M.T
        if np.any(pc[:, 2] <= NEAR_M):
            return 0, 0, w, h
        clip = pc @ P.T
        u = (clip[:, 0] / clip[:, 3] + 1.0) * (w / 2.0)
        v = (clip[:, 1] / clip[:, 3] + 1.0) * (h / 2.0)
        x0, x1 = min(x0, float(u.min())), max(x1, float(u.max()))
        y0, y1 = min(y0, float(v.min())), max(y1, float(v.max()))
    if not boxes or x0 >= w + 1 or y0 >= h + 1 or x1 <= -1 or y1 <= -1:
        return None
    ix0, iy0 = max(0, math.floor(x0) - 1), max(0, math.floor(y0) - 1)
    ix1, iy1 = min(w, math.ceil(x1) + 1), min(h, math.ceil(y1) + 1)
    if ix1 <= ix0 or iy1 <= iy0:
        return None
    return ix0, iy0, ix1 - ix0, iy1 - iy0


class _Scene:
    """GL-thread objects of one world: the texel buffer, the vertices, the draw ranges."""

    def __init__(
        self, ctx: moderngl.Context, progs: dict[str, moderngl.Program], texels: U8, parts: list[MeshPart]
    ) -> None:
        packed = packed_texels(texels)
        if packed.nbytes > ctx.info["GL_MAX_SHADER_STORAGE_BLOCK_SIZE"]:
            raise ValueError(f"{len(texels)} texels exceed the GL's largest shader storage block")
        self.texels = ctx.buffer(packed.tobytes())
        self.ranges: dict[str, tuple[int, int]] = {}
        first = 0
        for p in parts:
            self.ranges[p.name] = (first, len(p.positions))
            first += len(p.positions)
        rec = np.zeros(first, dtype=[("pos", "f4", 3), ("tc", "f4", 2), ("tex", "i4", 3)])
        rec["pos"] = np.concatenate([p.positions for p in parts])
        rec["tc"] = np.concatenate([p.texcoords for p in parts])
        rec["tex"] = np.concatenate([p.tex for p in parts])
        shade = np.concatenate([np.repeat(p.shade.astype(np.float32), 3) for p in parts])
        # the room's triangle centres: its draw is sorted nearest first every frame (llvmpipe skips
        # shading what the depth test already hides: ~15 % of a frame's cost here)
        room = next(p for p in parts if not p.name)
        self.room_first = self.ranges[""][0]
        # each body's box in its own frame: where on the screen it can draw (RoomCache)
        self.boxes = {p.name: (p.positions.min(axis=0), p.positions.max(axis=0)) for p in parts if p.name}
        self.centres = room.positions.reshape(-1, 3, 3).mean(axis=1)
        self.vbo = ctx.buffer(rec.tobytes())
        self.shade = ctx.buffer(shade.tobytes())
        self.ibo = ctx.buffer(np.arange(first, dtype=np.uint32).tobytes())
        self.vaos = {
            d: ctx.vertex_array(
                prog,
                [(self.vbo, "3f 2f 3i", "pos", "tc", "tex"), (self.shade, "1f", "shade")],
                index_buffer=self.ibo,
                index_element_size=4,
            )
            for d, prog in progs.items()
        }

    def sort_room(self, M: F64) -> None:
        """Order the room's triangles nearest first for a camera at ``M`` (room -> camera)."""
        eye = -M[:3, :3].T @ M[:3, 3]
        order = np.argsort(np.einsum("ij,ij->i", self.centres - eye, self.centres - eye)).astype(np.uint32)
        idx = self.room_first + 3 * order[:, None] + np.arange(3, dtype=np.uint32)
        self.ibo.write(idx.astype(np.uint32).tobytes(), offset=4 * self.room_first)

    def release(self) -> None:
        for v in self.vaos.values():
            v.release()
        self.vbo.release()
        self.ibo.release()
        self.shade.release()
        self.texels.release()


def _uniform(prog: moderngl.Program, name: str) -> moderngl.Uniform:
    u = prog[name]
    assert isinstance(u, moderngl.Uniform), name
    return u


class _Gl:
    """The context and what lives in it; used by the render thread only."""

    def __init__(self) -> None:
        os.environ.setdefault("LP_NUM_THREADS", str(LP_THREADS))
        settings: dict[str, Any] = {"backend": "egl"}  # headless; the stub types **settings wrongly
        self.ctx = moderngl.create_standalone_context(require=430, **settings)
        self.info = f"{self.ctx.info['GL_RENDERER']}, OpenGL {self.ctx.info['GL_VERSION']}"
        defines = {"rgbd": "#define WITH_DEPTH", "rgb": "", "i420": "#define WITH_YUV"}
        self.progs = {
            m: self.ctx.program(
                vertex_shader=_VERTEX,
                fragment_shader=_constants(_FRAGMENT.replace("#version 430", "#version 430\n" + defines[m])),
            )
            for m in MODES
        }
        self.uniforms = {m: (_uniform(p, "P"), _uniform(p, "M")) for m, p in self.progs.items()}
        self.scenes: dict[int, _Scene] = {}
        # a camera standing still (the parked rover's): its room picture, kept per (scene, width, height)
        self.rooms: dict[tuple[int, int, int], RoomCache] = {}
        self.room_seen: dict[tuple[int, int, int], bytes] = {}  # the last view drawn in full
        self.fbos: dict[tuple[int, int, str], tuple[moderngl.Framebuffer, ...]] = {}
        lib = ctypes.CDLL(ctypes.util.find_library("GL") or "libGL.so.1")
        # ctypes releases the GIL for the call: llvmpipe rasterises the frame inside glReadPixels
        self.read_pixels = lib.glReadPixels
        self.read_pixels.argtypes = [ctypes.c_int] * 4 + [ctypes.c_uint, ctypes.c_uint, ctypes.c_void_p]
        self.read_pixels.restype = None
        self.read_buffer = lib.glReadBuffer
        self.read_buffer.argtypes = [ctypes.c_uint]
        self.read_buffer.restype = None
        self.pixel_store = lib.glPixelStorei
        self.pixel_store.argtypes = [ctypes.c_uint, ctypes.c_int]
        self.pixel_store.restype = None
        # glClear's float colour is undefined for an integer attachment: clear each buffer by its type
        self.clear_uint = lib.glClearBufferuiv
        self.clear_uint.argtypes = [ctypes.c_uint, ctypes.c_int, ctypes.POINTER(ctypes.c_uint)]
        self.clear_uint.restype = None
        self.clear_float = lib.glClearBufferfv
        self.clear_float.argtypes = [ctypes.c_uint, ctypes.c_int, ctypes.POINTER(ctypes.c_float)]
        self.clear_float.restype = None
        self.zeros_u = (ctypes.c_uint * 4)()
        self.zeros_f = (ctypes.c_float * 4)()
        self.far = (ctypes.c_float * 1)(1.0)
        self.black_yuv = (ctypes.c_uint * 4)(16, 128, 128, 255)  # black in limited-range YUV

    def fbo(self, w: int, h: int, mode: str) -> tuple[moderngl.Framebuffer, ...]:
        """The framebuffer of a size and mode: colour (RGBA8UI; Y, U, V in mode "i420") and, in mode
        "rgbd", z (R32F)."""
        key = (w, h, mode)
        fbos = self.fbos.get(key)
        if fbos is None:
            if len(self.fbos) >= 6:
                for old in self.fbos.pop(next(iter(self.fbos))):
                    for a in (*old.color_attachments, old.depth_attachment):
                        if a is not None:
                            a.release()
                    old.release()
            if mode == "i420" and (w % 2 or h % 2):
                raise ValueError(f"YUV 4:2:0 needs an even image size, got {w}x{h}")
            attachments = [self.ctx.renderbuffer((w, h), 4, dtype="u1")]
            if mode == "rgbd":
                attachments.append(self.ctx.renderbuffer((w, h), 1, dtype="f4"))
            fbos = (self.ctx.framebuffer(attachments, self.ctx.depth_renderbuffer((w, h))),)
            self.fbos[key] = fbos
        return fbos

    def _read(self, attachment: int, x: int, y: int, w: int, h: int, fmt: int, typ: int, out: npt.NDArray[Any]) -> None:
        self.read_buffer(_GL_COLOR_ATTACHMENT0 + attachment)
        self.read_pixels(x, y, w, h, fmt, typ, out.ctypes.data)

    def render(self, scene_id: int, P: F64, draws: list[Draw], w: int, h: int, mode: str) -> tuple[U8, F32 | None]:
        scene = self.scenes[scene_id]
        if mode == "rgbd" and draws and not draws[-1].name and draws[-1].shade is None:
            slot = (scene_id, w, h)
            key = P.tobytes() + draws[-1].M.tobytes()
            room = self.rooms.get(slot)
            if room is None or room.key != key:
                if self.room_seen.get(slot) != key:  # the camera moved: draw it all
                    self.room_seen[slot] = key
                    return self._draw(scene, P, draws, w, h, mode)
                # the same view as the last frame: keep the room's picture, draw only the bodies over it
                if len(self.rooms) >= 4:
                    self.rooms.pop(next(iter(self.rooms)))
                room = self.rooms[slot] = self._room(scene, P, draws[-1], w, h, key)
            return self._over_room(scene, room, P, draws[:-1], w, h)
        return self._draw(scene, P, draws, w, h, mode)

    def _room(self, scene: _Scene, P: F64, draw: Draw, w: int, h: int, key: bytes) -> RoomCache:
        rgb, z = self._draw(scene, P, [draw], w, h, "rgbd")
        assert z is not None
        d = np.empty((h, w), np.float32)
        self.read_pixels(0, 0, w, h, _GL_DEPTH_COMPONENT, _GL_FLOAT, d.ctypes.data)
        return RoomCache(key, rgb, z, d)

    def _over_room(
        self, scene: _Scene, room: RoomCache, P: F64, bodies: list[Draw], w: int, h: int
    ) -> tuple[U8, F32 | None]:
        """The frame of ``room`` with ``bodies`` drawn in it: each pixel a body's where one is drawn and the
        room's depth buffer is not strictly nearer, as when the bodies are drawn first and the room after."""
        rgb, z = room.rgb.copy(), room.z.copy()
        rect = screen_rect([(scene.boxes[b.name], b.M) for b in bodies], P, w, h)
        if rect is None:
            return rgb, z
        x0, y0, rw, rh = rect
        fbos = self.fbo(w, h, "rgbd")
        fbos[0].scissor = rect  # clears and draws stay inside the bodies' rectangle
        try:
            b_rgb, b_z = self._draw(scene, P, bodies, w, h, "rgbd", rect)
        finally:
            fbos[0].scissor = None  # type: ignore[assignment]  # None: no scissor test (the stub says a tuple)
        assert b_z is not None
        b_d = np.empty((rh, rw), np.float32)
        self.read_pixels(x0, y0, rw, rh, _GL_DEPTH_COMPONENT, _GL_FLOAT, b_d.ctypes.data)
        sub = np.s_[y0 : y0 + rh, x0 : x0 + rw]
        # a body's fragment passed the clear (1.0); the room's wins only when strictly nearer (drawn after)
        mask = (b_d < 1.0) & (b_d <= room.d[sub])
        rgb[sub][mask] = b_rgb[mask]
        z[sub][mask] = b_z[mask]
        return rgb, z

    def _draw(
        self,
        scene: _Scene,
        P: F64,
        draws: list[Draw],
        w: int,
        h: int,
        mode: str,
        rect: tuple[int, int, int, int] | None = None,
    ) -> tuple[U8, F32 | None]:
        """Draw ``draws`` in the framebuffer of (w, h, mode) and read back the frame (or ``rect`` of it:
        x, y, width, height)."""
        fbos = self.fbo(w, h, mode)
        fbos[0].use()
        self.ctx.enable_only(moderngl.DEPTH_TEST)  # no culling, no blending
        # colour 0 (black) and depth 0 where nothing is hit
        self.clear_uint(_GL_COLOR, 0, self.black_yuv if mode == "i420" else self.zeros_u)
        if mode == "rgbd":
            self.clear_float(_GL_COLOR, 1, self.zeros_f)
        self.clear_float(_GL_DEPTH, 0, self.far)
        u_P, u_M = self.uniforms[mode]
        vao = scene.vaos[mode]
        scene.texels.bind_to_storage_buffer(0)
        u_P.write(P.T.astype(np.float32).tobytes())
        for d in draws:
            first, n = scene.ranges[d.name]
            if d.shade is not None:
                scene.shade.write(np.repeat(d.shade.astype(np.float32), 3).tobytes(), offset=4 * first)
            if not d.name:
                scene.sort_room(d.M)
            u_M.write(d.M.T.astype(np.float32).tobytes())
            vao.render(vertices=n, first=first)
        self.pixel_store(_GL_PACK_ALIGNMENT, 1)
        if mode == "i420":
            yuva = np.empty((h, w, 4), np.uint8)
            self._read(0, 0, 0, w, h, _GL_RGBA_INTEGER, _GL_UNSIGNED_BYTE, yuva)  # a plain copy, no conversion
            out = np.empty((h * 3 // 2, w), np.uint8)
            kernels.i420_planes(yuva, out)
            return out, None
        x0, y0, rw, rh = rect or (0, 0, w, h)
        rgb = np.empty((rh, rw, 3), np.uint8)
        self._read(0, x0, y0, rw, rh, _GL_RGB_INTEGER, _GL_UNSIGNED_BYTE, rgb)
        z: F32 | None = None
        if mode == "rgbd":
            z = np.empty((rh, rw), np.float32)
            self._read(1, x0, y0, rw, rh, _GL_RED, _GL_FLOAT, z)
        return rgb, z

    def release(self) -> None:
        for s in self.scenes.values():
            s.release()
        self.scenes.clear()
        self.ctx.release()


class GlRenderer:
    """One OpenGL context on its own thread; every call is a request on its queue.

    Raises :class:`GlUnavailable` (naming the reason) when no context can be made."""

    def __init__(self) -> None:
        self._q: queue.SimpleQueue[tuple[Callable[[_Gl], Any], Future[Any]] | None] = queue.SimpleQueue()
        self._ids = itertools.count(1)
        ready: Future[str] = Future()
        self._thread = threading.Thread(target=self._run, args=(ready,), name="sim-gl", daemon=True)
        self._thread.start()
        self.info = ready.result()
        self._closed = False

    def _run(self, ready: Future[str]) -> None:
        try:
            gl = _Gl()
        except Exception as exc:  # no libEGL, no driver, no device: the caller falls back
            ready.set_exception(GlUnavailable(f"{type(exc).__name__}: {exc}"))
            return
        ready.set_result(gl.info)
        while (item := self._q.get()) is not None:
            fn, fut = item
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                fut.set_result(fn(gl))
            except BaseException as exc:  # handed to the waiting caller, raised there
                fut.set_exception(exc)
        gl.release()

    def _call(self, fn: Callable[[_Gl], T]) -> T:
        fut: Future[T] = Future()
        self._q.put((fn, fut))
        return fut.result()

    def _post(self, fn: Callable[[_Gl], None]) -> None:
        self._q.put((fn, Future()))

    def add_scene(self, texels: U8, parts: list[MeshPart]) -> int:
        """Upload a world (its texel array and its parts); returns the scene's id."""
        sid = next(self._ids)

        def add(gl: _Gl) -> None:
            gl.scenes[sid] = _Scene(gl.ctx, gl.progs, texels, parts)

        self._call(add)
        return sid

    def drop_scene(self, scene_id: int) -> None:
        """Free a scene's GL objects (asynchronously: safe from any thread, a finalizer too)."""

        def drop(gl: _Gl) -> None:
            s = gl.scenes.pop(scene_id, None)
            if s is not None:
                s.release()
            for slot in [k for k in (*gl.rooms, *gl.room_seen) if k[0] == scene_id]:
                gl.rooms.pop(slot, None)
                gl.room_seen.pop(slot, None)

        if not self._closed:
            self._post(drop)

    def render(
        self, scene_id: int, P: F64, draws: list[Draw], width: int, height: int, mode: str = "rgbd"
    ) -> tuple[U8, F32 | None]:
        """Draw ``draws`` of a scene (in order: the depth test keeps the nearest) with projection
        ``P``. ``mode`` "rgbd": colour (H x W x 3) and camera z (H x W, 0 = nothing hit); "rgb": the
        colour alone; "i420": YUV 4:2:0 planes ((3H/2) x W, :func:`i420_of`) alone."""
        if mode not in MODES:
            raise ValueError(f"unknown render mode {mode!r}: expected one of {', '.join(MODES)}")
        return self._call(lambda gl: gl.render(scene_id, P, draws, width, height, mode))

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._q.put(None)
            self._thread.join(timeout=5.0)


class _Shared:
    """The process's renderer: made on first use, once (a failure is remembered and warned about
    once). GL state does not survive ``fork``: a child forked from a process that had a context uses
    the ray caster (with a warning); one forked before any context makes its own."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.pid = os.getpid()
        self.renderer: GlRenderer | None = None
        self.failed = False

    def get(self) -> GlRenderer | None:
        with self.lock:
            if self.pid != os.getpid():
                inherited = self.renderer is not None
                self.pid, self.renderer, self.failed = os.getpid(), None, inherited
                if inherited:
                    log.warning(
                        "no OpenGL context (process forked from one that had a GL context; start workers "
                        "with the 'spawn' method): the cameras fall back to the ray caster"
                    )
            if self.renderer is None and not self.failed:
                try:
                    self.renderer = GlRenderer()
                except GlUnavailable as exc:
                    self.failed = True
                    log.warning("no OpenGL context (%s): the cameras fall back to the ray caster", exc)
                else:
                    log.info("cameras rasterised with OpenGL: %s", self.renderer.info)
                    atexit.register(self.renderer.close)
            return self.renderer


_shared = _Shared()


def shared_renderer() -> GlRenderer | None:
    """The process's GL renderer, or None (warned once) when no GL context can be made."""
    return _shared.get()
