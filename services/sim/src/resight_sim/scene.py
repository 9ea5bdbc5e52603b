"""The scene file: a JSON description of the room, its furniture, clutter and poster.

``load_scene(path)`` validates every field and raises :class:`SceneError` naming the file and the
field (``default.json: objects[2].size_m: expected 3 positive numbers``). The default scene ships
in the package (``resight_sim/scenes/default.json``); the format is documented in the README.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from resight_sim import textures

FORMAT = "resight-sim-scene/1"
WALLS = ("x_min", "x_max", "y_min", "y_max")


class SceneError(ValueError):
    """A scene file that cannot be used; the message names the file and the field."""


@dataclass(frozen=True)
class ObjectSpec:
    name: str
    kind: str  # "box" | "table"
    center_m: tuple[float, float]  # x, y of the footprint centre
    size_m: tuple[float, float, float]  # length (along its x), width, height
    yaw_rad: float = 0.0
    z_m: float = 0.0  # height of its bottom above the floor
    texture: str = "wood"


@dataclass(frozen=True)
class ClutterSpec:
    count: int = 0
    min_size_m: float = 0.1
    max_size_m: float = 0.4
    keep_out: tuple[tuple[float, float, float, float], ...] = ()  # (xmin, ymin, xmax, ymax)


@dataclass(frozen=True)
class PosterSpec:
    text: str
    wall: str  # one of WALLS
    along_m: float  # centre along the wall (world y for x walls, x for y walls)
    height_m: float  # centre height above the floor
    size_m: tuple[float, float]  # width, height


@dataclass(frozen=True)
class SceneSpec:
    source: str
    room_min_m: tuple[float, float, float]
    room_max_m: tuple[float, float, float]
    wall_textures: dict[str, str]
    floor_texture: str
    ceiling_texture: str
    texel_m: float
    light_dir: tuple[float, float, float]
    objects: tuple[ObjectSpec, ...]
    clutter: ClutterSpec
    poster: PosterSpec | None
    extra: dict[str, Any] = field(default_factory=dict)


def default_scene_path() -> Path:
    return Path(str(resources.files("resight_sim").joinpath("scenes/default.json")))


class _Reader:
    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, where: str, what: str) -> SceneError:
        return SceneError(f"{self.source}: {where}: {what}")

    def obj(self, value: object, where: str) -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.fail(where, f"expected an object, got {type(value).__name__}")
        return value

    def num(
        self,
        d: dict[str, Any],
        key: str,
        where: str,
        default: float | None = None,
        lo: float = -math.inf,
        hi: float = math.inf,
    ) -> float:
        if key not in d:
            if default is None:
                raise self.fail(f"{where}.{key}", "missing")
            return default
        v = d[key]
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise self.fail(f"{where}.{key}", f"expected a finite number, got {v!r}")
        if not lo <= v <= hi:
            raise self.fail(f"{where}.{key}", f"{v} outside [{lo}, {hi}]")
        return float(v)

    def vec(
        self,
        d: dict[str, Any],
        key: str,
        where: str,
        n: int,
        positive: bool = False,
        default: tuple[float, ...] | None = None,
    ) -> tuple[float, ...]:
        if key not in d:
            if default is None:
                raise self.fail(f"{where}.{key}", "missing")
            return default
        v = d[key]
        ok = (
            isinstance(v, list)
            and len(v) == n
            and all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in v)
        )
        if ok and positive:
            ok = all(x > 0 for x in v)
        if not ok:
            kind = "positive numbers" if positive else "numbers"
            raise self.fail(f"{where}.{key}", f"expected {n} {kind}, got {v!r}")
        return tuple(float(x) for x in v)

    def text(
        self,
        d: dict[str, Any],
        key: str,
        where: str,
        default: str | None = None,
        choices: tuple[str, ...] | None = None,
    ) -> str:
        if key not in d:
            if default is None:
                raise self.fail(f"{where}.{key}", "missing")
            return default
        v = d[key]
        if not isinstance(v, str) or not v:
            raise self.fail(f"{where}.{key}", f"expected a non-empty string, got {v!r}")
        if choices is not None and v not in choices:
            raise self.fail(f"{where}.{key}", f"{v!r} is not one of {', '.join(choices)}")
        return v


def parse_scene(data: object, source: str) -> SceneSpec:
    """Validate a decoded scene document; ``source`` names it in errors."""
    r = _Reader(source)
    top = r.obj(data, "top level")
    fmt = top.get("format")
    if fmt != FORMAT:
        raise r.fail("format", f"expected {FORMAT!r}, got {fmt!r}")
    styles = tuple(textures.STYLES)
    room = r.obj(top.get("room"), "room")
    rmin = r.vec(room, "min_m", "room", 3)
    rmax = r.vec(room, "max_m", "room", 3)
    size = [b - a for a, b in zip(rmin, rmax, strict=True)]
    if min(size) < 1.0 or max(size) > 50.0:
        raise r.fail("room", f"size {size} m must be between 1 and 50 m on every axis")
    if not (rmin[0] < 0 < rmax[0] and rmin[1] < 0 < rmax[1]) or rmin[2] != 0.0:
        raise r.fail("room", "the origin (rover start) must be inside the room and the floor at z = 0")
    walls_in = r.obj(room.get("walls", {}), "room.walls")
    walls = {w: r.text(walls_in, w, "room.walls", "plaster", styles) for w in WALLS}
    unknown = set(walls_in) - set(WALLS)
    if unknown:
        raise r.fail("room.walls", f"unknown wall(s) {sorted(unknown)}; walls are {', '.join(WALLS)}")
    floor = r.text(room, "floor", "room", "tiles", styles)
    ceiling = r.text(room, "ceiling", "room", "plaster", styles)
    texel = r.num(top, "texel_m", "top level", 0.006, 0.001, 0.05)
    light = r.vec(top, "light_dir", "top level", 3, default=(0.3, 0.5, 0.8))
    if math.hypot(*light) < 1e-6:
        raise r.fail("light_dir", "must not be zero")

    objs_in = top.get("objects", [])
    if not isinstance(objs_in, list):
        raise r.fail("objects", "expected a list")
    objects: list[ObjectSpec] = []
    names: set[str] = set()
    for i, o in enumerate(objs_in):
        where = f"objects[{i}]"
        d = r.obj(o, where)
        name = r.text(d, "name", where, f"object{i}")
        if name in names:
            raise r.fail(f"{where}.name", f"duplicate name {name!r}")
        names.add(name)
        cx, cy = r.vec(d, "center_m", where, 2)
        sx, sy, sz = r.vec(d, "size_m", where, 3, positive=True)
        z = r.num(d, "z_m", where, 0.0, 0.0)
        if not (rmin[0] <= cx <= rmax[0] and rmin[1] <= cy <= rmax[1]) or z + sz > rmax[2]:
            raise r.fail(where, f"{name!r} lies outside the room")
        objects.append(
            ObjectSpec(
                name=name,
                kind=r.text(d, "kind", where, "box", ("box", "table")),
                center_m=(cx, cy),
                size_m=(sx, sy, sz),
                yaw_rad=math.radians(r.num(d, "yaw_deg", where, 0.0, -360, 360)),
                z_m=z,
                texture=r.text(d, "texture", where, "wood", styles),
            )
        )

    cl = r.obj(top.get("clutter", {}), "clutter")
    keep: list[tuple[float, float, float, float]] = []
    ko = cl.get("keep_out", [])
    if not isinstance(ko, list):
        raise r.fail("clutter.keep_out", "expected a list of [xmin, ymin, xmax, ymax]")
    for j, box in enumerate(ko):
        b = r.vec({"box": box}, "box", f"clutter.keep_out[{j}]", 4)
        keep.append((b[0], b[1], b[2], b[3]))
    lo_s = r.num(cl, "min_size_m", "clutter", 0.1, 0.02, 2.0)
    clutter = ClutterSpec(
        count=int(r.num(cl, "count", "clutter", 0, 0, 200)),
        min_size_m=lo_s,
        max_size_m=r.num(cl, "max_size_m", "clutter", 0.4, lo_s, 2.0),
        keep_out=tuple(keep),
    )

    poster: PosterSpec | None = None
    if "poster" in top:
        p = r.obj(top["poster"], "poster")
        w, h = r.vec(p, "size_m", "poster", 2, positive=True)
        poster = PosterSpec(
            text=r.text(p, "text", "poster"),
            wall=r.text(p, "wall", "poster", choices=WALLS),
            along_m=r.num(p, "along_m", "poster"),
            height_m=r.num(p, "height_m", "poster", lo=h / 2, hi=rmax[2] - h / 2),
            size_m=(w, h),
        )
    return SceneSpec(
        source=source,
        room_min_m=(rmin[0], rmin[1], rmin[2]),
        room_max_m=(rmax[0], rmax[1], rmax[2]),
        wall_textures=walls,
        floor_texture=floor,
        ceiling_texture=ceiling,
        texel_m=texel,
        light_dir=(light[0], light[1], light[2]),
        objects=tuple(objects),
        clutter=clutter,
        poster=poster,
    )


def load_scene(path: Path | None = None) -> SceneSpec:
    """Read and validate a scene file (None = the default scene shipped with the package)."""
    p = default_scene_path() if path is None else Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise SceneError(f"{p}: cannot read scene file ({exc.strerror or exc})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SceneError(f"{p}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    return parse_scene(data, str(p))
