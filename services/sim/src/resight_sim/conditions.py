"""A harder world (issue 13, items 2 and 3): the world changes between the rover's mapping and the drone's
flight, and the drone flies like a small drone. Every condition is a setting with a strength, ``off`` /
``nominal`` / ``harder`` (``RESIGHT_SIM_*``); ``off`` everywhere is the former world exactly (tested).

World changes (:class:`WorldChanges`, applied once at ``change_at_s`` simulated seconds, after the rover has
mapped — the lock-step mission maps in its first 0.2 s):

- ``LIGHTING``: a ceiling lamp ahead of the rover lights the room while it maps and is switched off for the
  flight; the rest of the room's light dims and shifts colour (daylight going, tungsten staying).
- ``FURNITURE``: seeded objects in the rover's field of view at its start move (shifted and turned) or
  disappear; they are dynamic bodies (``prop/<name>``) from the start, where the scene put them, so the map
  shows them there.

The drone (:class:`FlightConditions`, :class:`resight_sim.drone.DroneModel`):

- ``HOVER_DRIFT``: the hover drift (an Ornstein-Uhlenbeck velocity) grows with the height over the surface
  below and over low-texture floor, where the Tello's downward vision positioning loses hold; a plain mat
  lies on the floor under the landing mission's path so that the drone crosses one.
- ``GUSTS``: gusts (draughts, the rover's and the room's air) as half-sine velocity pulses at Poisson times.
- ``GROUND_EFFECT``: each rotor's thrust near a surface (Cheeseman & Bennett) cushions the descent and, over
  the edge of the small raised deck, pushes the drone sideways (towards the side with the less surface
  under it); the firmware cuts the motors a few centimetres above the surface and the drone drops, keeping
  its sideways speed, and slides a little on contact.
- ``BATTERY_SAG``: a climb draws more current: the battery drains faster, the reported percentage sags
  while climbing (recovering with a lag), and climbs fall a little short.

Figures: published where one exists (the simulator's README says which), otherwise our assumptions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from resight_sim.camera import STRENGTHS, Strength

F64 = npt.NDArray[np.float64]

CONDITIONS: tuple[str, ...] = ("lighting", "furniture", "hover_drift", "gusts", "ground_effect", "battery_sag")


def check_strength(name: str, value: str) -> Strength:
    if value not in STRENGTHS:
        raise ValueError(f"{name}: expected one of {', '.join(STRENGTHS)}, got {value!r}")
    return value  # type: ignore[return-value]


# --- the world ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Lighting:
    lamp_m: tuple[float, float, float]  # the lamp (world frame): a pendant lamp ahead of the rover
    lamp_gain: float  # its light at 1 m over the room's, a surface facing it (while mapping)
    lamp_falloff_m: float  # 1 / (1 + (d / falloff)²)
    brightness: float  # the room's light for the flight, × (lamp off)
    tint_rgb: tuple[float, float, float]  # and its colour, × per channel


LIGHTING: dict[str, Lighting | None] = {
    "off": None,
    "nominal": Lighting((2.0, 0.4, 1.9), 1.0, 1.2, 0.85, (1.05, 1.0, 0.90)),
    "harder": Lighting((2.0, 0.4, 1.9), 1.6, 1.4, 0.70, (1.10, 1.0, 0.80)),
}


@dataclass(frozen=True)
class Furniture:
    moved: int  # objects that move
    removed: int  # objects that disappear
    shift_m: tuple[float, float]  # how far a moved object goes (uniform)
    yaw_deg: float  # and how much it turns (uniform ±)
    max_size_m: float  # only objects no longer than this change (a small room's furniture stays)


FURNITURE: dict[str, Furniture | None] = {
    "off": None,
    "nominal": Furniture(3, 1, (0.15, 0.4), 20.0, 0.8),
    "harder": Furniture(6, 2, (0.3, 0.8), 45.0, math.inf),
}

# The rover's start field of view (its camera's 69.4° horizontal FOV, a little wider) and range: objects
# whose centre is inside it are the ones the map shows, so the ones worth moving.
MOVABLE_HALF_ANGLE_RAD = math.radians(38.0)
MOVABLE_RANGE_M = 7.0

# A plain mat on the floor (x0, y0, x1, y1 in the rover's start frame) under the landing mission's path
# (the "short" profile goes 1.3 m ahead and back), with HOVER_DRIFT on: low texture for the downward vision.
LOW_TEXTURE_MAT_M = (0.45, -0.45, 1.85, 0.45)
MAT_RGB = (118, 116, 112)
MAT_NOISE_SD = 1.0  # luma levels: a felt mat, nearly featureless


@dataclass(frozen=True)
class WorldChanges:
    lighting: Strength = "off"
    furniture: Strength = "off"
    low_texture_mat: bool = False  # with HOVER_DRIFT on
    change_at_s: float = 0.25  # simulated seconds: the rover has mapped, the drone is about to fly

    @property
    def any(self) -> bool:
        return self.lighting != "off" or self.furniture != "off"


def lamp_factor(points: F64, normals: F64, light: Lighting) -> npt.NDArray[np.float32]:
    """The lamp's light at surface points (N × 3) with unit normals (N × 3), as a factor over the room's
    light: gain · |n · l̂| / (1 + (d / falloff)²) (double-sided, as the room's shading is)."""
    v = np.asarray(light.lamp_m, np.float64)[None, :] - points
    d = np.linalg.norm(v, axis=1)
    cos = np.abs(np.einsum("ij,ij->i", normals, v)) / np.maximum(d, 1e-6)
    out: npt.NDArray[np.float32] = (light.lamp_gain * cos / (1.0 + (d / light.lamp_falloff_m) ** 2)).astype(np.float32)
    return out


def movers(
    candidates: list[tuple[str, float, float, float]], spec: Furniture, seed: int
) -> dict[str, tuple[float, float, float] | None]:
    """Which objects change and how: name → (dx, dy, dyaw_rad) for a moved one, None for a removed one.
    ``candidates``: (name, x, y, largest horizontal size) of the objects in the rover's view, in the scene's
    order; those longer than ``spec.max_size_m`` stay. Seeded by ``default_rng([seed, 61])``."""
    rng = np.random.default_rng([seed, 61])
    candidates = [c for c in candidates if c[3] <= spec.max_size_m]
    n = min(len(candidates), spec.moved + spec.removed)
    idx = rng.choice(len(candidates), size=n, replace=False) if n else np.zeros(0, np.int64)
    out: dict[str, tuple[float, float, float] | None] = {}
    for k, i in enumerate(idx):
        name = candidates[int(i)][0]
        if k < spec.removed:
            out[name] = None
            continue
        dist = float(rng.uniform(*spec.shift_m))
        ang = float(rng.uniform(-math.pi, math.pi))
        dyaw = math.radians(float(rng.uniform(-spec.yaw_deg, spec.yaw_deg)))
        out[name] = (dist * math.cos(ang), dist * math.sin(ang), dyaw)
    return out


# --- the drone ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class HoverDrift:
    sd_mps: float  # steady-state drift speed over textured floor near the surface
    per_m: float  # grows by this fraction per metre of height over the surface below
    low_texture_gain: float  # × (1 + gain) over a featureless floor (linear in between)
    contrast_ref: float  # luma σ (levels, over the downward camera's footprint) from which the floor is "textured"
    tau_s: float = 2.0


HOVER_DRIFT: dict[str, HoverDrift | None] = {
    "off": None,  # the former 6 mm/s everywhere (DroneParams.drift_sd_mps)
    "nominal": HoverDrift(0.008, 0.5, 3.0, 10.0),
    "harder": HoverDrift(0.012, 1.0, 6.0, 14.0),
}


@dataclass(frozen=True)
class Gusts:
    rate_per_s: float  # Poisson rate
    peak_mps: float  # half-sine velocity pulse, horizontal, random direction
    duration_s: float


GUSTS: dict[str, Gusts | None] = {
    "off": None,
    "nominal": Gusts(1 / 20, 0.12, 1.0),
    "harder": Gusts(1 / 8, 0.30, 1.5),
}


@dataclass(frozen=True)
class GroundEffect:
    rotor_radius_m: float  # Tello: 3-inch propellers (R ≈ 3.8 cm)
    rotor_offset_m: float  # rotor centres at (±o, ±o) in the body frame
    cushion: float  # descent speed ÷ (1 + cushion · (T_IGE/T_OGE − 1)) (mean over the rotors)
    push: float  # sideways acceleration = push · g · Σ_i (ratio_i − 1)/4 · (away from rotor i)
    cut_m: float  # the firmware cuts the motors this high over the surface: the final drop
    slide_sd_m: float  # sideways slide on contact, per axis


GROUND_EFFECT: dict[str, GroundEffect | None] = {
    "off": None,
    "nominal": GroundEffect(0.038, 0.035, 4.0, 2.0, 0.03, 0.004),
    "harder": GroundEffect(0.038, 0.035, 8.0, 4.0, 0.06, 0.012),
}


def thrust_ratio(z_m: F64, rotor_radius_m: float) -> F64:
    """Cheeseman & Bennett (1955): a rotor's thrust in ground effect over its thrust out of it at the same
    power, T_IGE / T_OGE = 1 / (1 − (R / 4z)²); clamped where the formula breaks down (z < R/2)."""
    z = np.maximum(np.asarray(z_m, np.float64), rotor_radius_m / 2)
    out: F64 = 1.0 / (1.0 - (rotor_radius_m / (4.0 * z)) ** 2)
    return out


@dataclass(frozen=True)
class BatterySag:
    drain_per_mps: float  # drain × (1 + this · climb speed in m/s)
    sag_pct_per_mps: float  # reported % sags by this × climb speed, first-order lag
    sag_tau_s: float
    climb_short: float  # climbs flown this fraction short


BATTERY_SAG: dict[str, BatterySag | None] = {
    "off": None,
    "nominal": BatterySag(1.0, 8.0, 1.5, 0.03),
    "harder": BatterySag(2.0, 16.0, 2.5, 0.06),
}


@dataclass(frozen=True)
class FlightConditions:
    hover_drift: Strength = "off"
    gusts: Strength = "off"
    ground_effect: Strength = "off"
    battery_sag: Strength = "off"

    @property
    def drift(self) -> HoverDrift | None:
        return HOVER_DRIFT[self.hover_drift]

    @property
    def gust(self) -> Gusts | None:
        return GUSTS[self.gusts]

    @property
    def ground(self) -> GroundEffect | None:
        return GROUND_EFFECT[self.ground_effect]

    @property
    def sag(self) -> BatterySag | None:
        return BATTERY_SAG[self.battery_sag]


@dataclass(frozen=True)
class Conditions:
    """Every condition of items 2 and 3 with its strength."""

    lighting: Strength = "off"
    furniture: Strength = "off"
    hover_drift: Strength = "off"
    gusts: Strength = "off"
    ground_effect: Strength = "off"
    battery_sag: Strength = "off"
    change_at_s: float = 0.25

    @classmethod
    def of(cls, change_at_s: float = 0.25, /, **strengths: str) -> Conditions:
        """Conditions from names → strengths; an unknown name or strength is refused by name."""
        for k, v in strengths.items():
            if k not in CONDITIONS:
                raise ValueError(f"unknown condition {k!r}: expected one of {', '.join(CONDITIONS)}")
            check_strength(k, v)
        return cls(change_at_s=change_at_s, **strengths)  # type: ignore[arg-type]

    @classmethod
    def all_at(cls, strength: str) -> Conditions:
        return cls.of(**dict.fromkeys(CONDITIONS, strength))

    @property
    def world(self) -> WorldChanges:
        return WorldChanges(self.lighting, self.furniture, self.hover_drift != "off", self.change_at_s)

    @property
    def flight(self) -> FlightConditions:
        return FlightConditions(self.hover_drift, self.gusts, self.ground_effect, self.battery_sag)

    def strengths(self) -> dict[str, str]:
        return {k: getattr(self, k) for k in CONDITIONS}
