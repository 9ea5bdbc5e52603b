"""The Tello's camera as a camera of its own: its lens (intrinsics and distortion) and its sensor
(auto-exposure, white balance, vignetting, noise, motion blur, rolling shutter), applied to the
rasteriser's pinhole picture. The rover's camera keeps its own, plainer response (``rover.RgbdSensor``).

Every effect has a strength, ``off`` / ``nominal`` / ``harder`` (``RESIGHT_SIM_CAMERA_*``); the figures
below are marked as published or as our assumption.

Lens (``CAMERA_LENS``):
- ``off``: the former ideal pinhole from DJI's 82.6° diagonal field of view (fx = fy ≈ 683 px), no distortion;
- ``nominal``: a published calibration of a real Tello at 960 × 720, ``clydemcqueen/tello_ros``
  ``tello_driver/cfg/camera_info.yaml`` (fx 921.2, fy 919.0, cx 459.9, cy 351.2, plumb_bob
  k1 −0.0335, k2 0.1052, p1 0.0013, p2 −0.0066);
- ``harder``: another unit, wider and with stronger barrel distortion and an off-centre principal point
  (fx 870, fy 866, cx 489, cy 372, k1 −0.12, k2 0.09, p1 0.002, p2 −0.004: our assumption, inside the
  680–920 px and few-hundredths-to-a-tenth ranges published calibrations span);
- ``RESIGHT_SIM_CAMERA_FILE``: any camera_info YAML instead.

How: the world is drawn as a pinhole (GL) with a focal length a little shorter than the lens's, so
that every pixel of the distorted picture sees something (no black corners), then one ``cv2.remap``
with fixed-point maps precomputed once per lens and scale bends it (Y, U and V planes in uint8: the
video path never leaves YUV 4:2:0). The sensor then acts on the planes:

- auto-exposure (``AUTO_EXPOSURE``): a gain that takes the scene's mean luma to 110 with a first-order
  lag (nominal τ 0.4 s, gain 0.5–2.5; harder τ 1.2 s, gain 0.35–3, and it over-exposes by 15 %): assumed;
- white balance (``WHITE_BALANCE``): the drone's own colour response (a warm cast: V +5, U −4 levels and
  90 % saturation nominal; V +10, U −8 and 80 % harder) and a grey-world correction that removes half
  of the scene's mean chroma with the same lag: assumed;
- vignetting (``VIGNETTING``): luma × (1 − a·r²), r = 1 at the image corner, a = 0.25 nominal, 0.45 harder;
- noise (``NOISE``): Gaussian, σ 1.5 (nominal) or 4 (harder) luma levels, half that on chroma, from a bank
  of 6 frames drawn once from the seed and picked by a seeded stream (no per-frame ``normal``);
- motion blur (``MOTION_BLUR``): a box blur along the image motion of the camera's rotation rate over the
  exposure time (8 ms nominal, 20 ms harder; the rates are the camera's own, from one frame to the next);
- rolling shutter (``ROLLING_SHUTTER``): rows read out over 20 ms (nominal) or 33 ms (harder), top first:
  the rotation during the read-out shears the picture (an affine warp, first order in the rates).

All of it is the same code for the live drone's video frames (``Simulation.drone_video_frame``) and the
lock-step images (``Simulation.drone_image``, I420 → RGB as the video decoder gives it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import numpy.typing as npt
from resight.camera_model import CameraModel, read_camera_info
from resight.geometry import intrinsics
from resight.v1 import common_pb2

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]

Strength = Literal["off", "nominal", "harder"]
STRENGTHS: tuple[str, ...] = ("off", "nominal", "harder")

TELLO_DFOV_RAD = math.radians(82.6)  # DJI: 82.6° diagonal


def ideal_tello() -> CameraModel:
    """The former camera: a pinhole from the 82.6° diagonal field of view, principal point centred."""
    f = math.hypot(960, 720) / 2 / math.tan(TELLO_DFOV_RAD / 2)
    return CameraModel(960, 720, f, f, 479.5, 359.5, name="tello_ideal_pinhole")


# clydemcqueen/tello_ros, tello_driver/cfg/camera_info.yaml (a real Tello, 960 x 720)
TELLO_ROS = CameraModel(
    960, 720, 921.170702, 919.018377, 459.904354, 351.238301, (-0.033458, 0.105152, 0.001256, -0.006647, 0.0), "tello"
)
# our assumption: another unit inside the published ranges, wider and more distorted
TELLO_HARDER = CameraModel(960, 720, 870.0, 866.0, 489.0, 372.0, (-0.12, 0.09, 0.002, -0.004, 0.0), "tello_harder")


def lens(strength: str, camera_file: Path | None = None) -> CameraModel:
    """The simulated lens of a strength, or the camera_info file's (which wins)."""
    if camera_file is not None:
        return read_camera_info(camera_file)
    if strength == "off":
        return ideal_tello()
    if strength == "nominal":
        return TELLO_ROS
    if strength == "harder":
        return TELLO_HARDER
    raise ValueError(f"unknown lens strength {strength!r}: expected one of {', '.join(STRENGTHS)}")


@dataclass(frozen=True)
class CameraEffects:
    """The sensor's strengths (``off`` everywhere: the rasteriser's picture as it is)."""

    auto_exposure: Strength = "nominal"
    white_balance: Strength = "nominal"
    vignetting: Strength = "nominal"
    noise: Strength = "nominal"
    # off by default: while the camera turns fast they cost ~1.5 ms a frame, more than the simulator's
    # CPU budget has left (resight bench sim); the robustness conditions turn them on
    motion_blur: Strength = "off"
    rolling_shutter: Strength = "off"

    @classmethod
    def off(cls) -> CameraEffects:
        return cls("off", "off", "off", "off", "off", "off")


@dataclass(frozen=True)
class DroneCameraConfig:
    lens: CameraModel = TELLO_ROS
    effects: CameraEffects = field(default_factory=CameraEffects)

    @classmethod
    def ideal(cls) -> DroneCameraConfig:
        """The former camera: the FOV pinhole and no sensor effects (the rasteriser's exact picture)."""
        return cls(ideal_tello(), CameraEffects.off())


_AE = {"nominal": (0.4, 0.5, 2.5, 1.0), "harder": (1.2, 0.35, 3.0, 1.15)}  # tau s, gain min, max, bias
_WB = {"nominal": (-4.0, 5.0, 0.9, 0.5), "harder": (-8.0, 10.0, 0.8, 0.5)}  # dU, dV, saturation, grey-world
_VIGNETTE = {"nominal": 0.25, "harder": 0.45}
_NOISE = {"nominal": 1.5, "harder": 4.0}  # luma sigma (levels)
_EXPOSURE_S = {"nominal": 0.008, "harder": 0.020}
_READOUT_S = {"nominal": 0.020, "harder": 0.033}
AE_TARGET_Y = 110.0
# a distorting lens's picture is drawn at this linear size and resampled by the lens's remap (which it
# needs anyway): ~28 % fewer pixels to rasterise, what keeps the camera within the simulator's CPU budget.
# The picture is that much softer: assumed no sharper than a Tello's (a small plastic lens, 2.5 Mbit/s
# H.264); the lock-step VO works at half size, where nothing is lost.
RENDER_SCALE = 0.85
NOISE_BANK = 6


def render_intrinsics(
    model: CameraModel, margin_px: float = 1.0, scale: float | None = None
) -> common_pb2.CameraIntrinsics:
    """The pinhole the world is drawn with before the lens bends it: fx/fy scaled down just enough (never
    up) that every distorted pixel's ray falls inside it, the principal point placed to centre those
    rays, at ``scale`` (default ``RENDER_SCALE``) of the picture's linear size (even: YUV 4:2:0)."""
    if not model.distorted:
        return model.pinhole_intrinsics()
    scale = RENDER_SCALE if scale is None else scale
    w, h = model.width, model.height
    n = 64
    edge = np.concatenate(
        [
            np.stack([np.linspace(0, w - 1, n), np.zeros(n)], 1),
            np.stack([np.linspace(0, w - 1, n), np.full(n, h - 1.0)], 1),
            np.stack([np.zeros(n), np.linspace(0, h - 1, n)], 1),
            np.stack([np.full(n, w - 1.0), np.linspace(0, h - 1, n)], 1),
        ]
    )
    xy = cv2.undistortPoints(edge.reshape(-1, 1, 2), model.K, model.D).reshape(-1, 2)
    (x0, y0), (x1, y1) = xy.min(0), xy.max(0)
    s = min(1.0, (w - 1 - 2 * margin_px) / ((x1 - x0) * model.fx), (h - 1 - 2 * margin_px) / ((y1 - y0) * model.fy))
    fx, fy = model.fx * s, model.fy * s
    cx = (w - 1) / 2 - fx * (x0 + x1) / 2
    cy = (h - 1) / 2 - fy * (y0 + y1) / 2
    wr, hr = 2 * round(w * scale / 2), 2 * round(h * scale / 2)
    sx, sy = wr / w, hr / h
    return intrinsics(wr, hr, fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5)


def _fixed_maps(mx: F32, my: F32) -> tuple[npt.NDArray[np.int16], npt.NDArray[np.uint16]]:
    a, b = cv2.convertMaps(mx, my, cv2.CV_16SC2)
    return np.asarray(a, np.int16), np.asarray(b, np.uint16)


@dataclass(frozen=True)
class LensMaps:
    """One lens at one scale: the pinhole to render and the remap of the luma and chroma planes."""

    model: CameraModel
    render: common_pb2.CameraIntrinsics
    y: tuple[npt.NDArray[np.int16], npt.NDArray[np.uint16]] | None
    uv: tuple[npt.NDArray[np.int16], npt.NDArray[np.uint16]] | None
    r2: F32  # (H, W) squared radius, 1 at the corners (vignetting)

    @classmethod
    def build(cls, model: CameraModel) -> LensMaps:
        r = render_intrinsics(model)
        w, h = model.width, model.height
        Kr = np.array([[r.fx, 0, r.cx], [0, r.fy, r.cy], [0, 0, 1.0]])
        ymaps = uvmaps = None
        if model.distorted:
            u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
            p = cv2.undistortPoints(np.stack([u, v], -1).reshape(-1, 1, 2), model.K, model.D, P=Kr)
            m = p.reshape(h, w, 2).astype(np.float32)
            ymaps = _fixed_maps(np.ascontiguousarray(m[..., 0]), np.ascontiguousarray(m[..., 1]))
            # a chroma sample (i, j) sits at luma (2j + 0.5, 2i + 0.5)
            uc, vc = np.meshgrid(2 * np.arange(w // 2) + 0.5, 2 * np.arange(h // 2) + 0.5)
            pc = cv2.undistortPoints(np.stack([uc, vc], -1).reshape(-1, 1, 2), model.K, model.D, P=Kr)
            mc = ((pc.reshape(h // 2, w // 2, 2) - 0.5) / 2).astype(np.float32)
            uvmaps = _fixed_maps(np.ascontiguousarray(mc[..., 0]), np.ascontiguousarray(mc[..., 1]))
        xs = (np.arange(w, dtype=np.float32) - (w - 1) / 2) / ((w - 1) / 2)
        ys = (np.arange(h, dtype=np.float32) - (h - 1) / 2) / ((h - 1) / 2)
        r2 = ((xs[None, :] ** 2 + ys[:, None] ** 2) / 2).astype(np.float32)
        return cls(model, r, ymaps, uvmaps, r2)


def _rotation_rate(R_prev: F64, R_now: F64, dt: float) -> F64:
    """The camera's angular velocity (rad/s) in its own frame between two orientations (world <- camera)."""
    dR = R_prev.T @ R_now
    rvec, _ = cv2.Rodrigues(dR)
    out: F64 = np.asarray(rvec, np.float64).reshape(3) * (1.0 / dt)
    return out


class DroneCamera:
    """One drone's camera: its lens maps (per scale, built once) and its sensor's state (the exposure
    and white-balance loops, the last pose for the rates, the noise stream). ``process`` turns the
    pinhole I420 planes rendered at ``maps(scale).render`` into the camera's picture."""

    def __init__(self, config: DroneCameraConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.model = config.lens
        self._rng = rng
        self._bank_seed = int(rng.integers(0, 2**31))
        self._maps: dict[float, LensMaps] = {}
        self._vignette: dict[tuple[float, str], U8] = {}
        self._noise: dict[tuple[int, int], list[tuple[U8, U8]]] = {}
        self._gain: float | None = None
        self._wb: tuple[float, float] = (0.0, 0.0)  # grey-world correction of U, V (levels)
        self._t_s: float | None = None
        self._dt = 0.0
        self._R: F64 | None = None
        self._rate = np.zeros(3)

    @property
    def identity(self) -> bool:
        """Nothing to do beyond the pinhole render (the lens is one and every effect is off)."""
        return not self.model.distorted and self.config.effects == CameraEffects.off()

    def intrinsics(self, scale: float = 1.0) -> common_pb2.CameraIntrinsics:
        """The camera's true intrinsics (and distortion) at a scale: what a perfect calibration gives."""
        return self.lens_at(scale).intrinsics()

    def lens_at(self, scale: float) -> CameraModel:
        return self.model if scale == 1.0 else self.model.scaled(scale)

    def maps(self, scale: float = 1.0) -> LensMaps:
        m = self._maps.get(scale)
        if m is None:
            m = self._maps[scale] = LensMaps.build(self.lens_at(scale))
        return m

    # --- the sensor's loops --------------------------------------------------------------------
    def observe(self, t_s: float, R_world_camera: F64) -> None:
        """Advance the rates to a frame at ``t_s`` seen from orientation ``R_world_camera``."""
        if self._t_s is not None and self._R is not None and t_s > self._t_s:
            self._rate = _rotation_rate(self._R, R_world_camera, t_s - self._t_s)
        elif self._t_s is not None and t_s < self._t_s:  # time went back (a reset): start again
            self._rate = np.zeros(3)
            self._gain = None
        if self._t_s is None or t_s != self._t_s:
            self._dt = 0.0 if self._t_s is None or t_s < self._t_s else t_s - self._t_s
            self._t_s, self._R = t_s, R_world_camera.copy()
        else:
            self._dt = 0.0

    def _lag(self, tau_s: float) -> float:
        """The fraction of the way to the target a loop of time constant tau moves this frame."""
        return 1.0 - math.exp(-self._dt / tau_s) if self._dt > 0 else 0.0

    # --- the picture ---------------------------------------------------------------------------
    def process(self, planes: U8, scale: float = 1.0) -> U8:
        """The camera's I420 picture ((3H/2) x W) from the pinhole render's (a new array)."""
        m = self.maps(scale)
        w, h = m.model.width, m.model.height
        q = (h // 2) * (w // 2)
        wr, hr = int(m.render.width), int(m.render.height)
        if planes.shape != (hr * 3 // 2, wr):
            raise ValueError(f"planes are {planes.shape}, the render is {wr}x{hr} (I420: {hr * 3 // 2}x{wr})")
        qr = (hr // 2) * (wr // 2)
        src_y = planes[:hr]
        src_u = planes[hr:].reshape(-1)[:qr].reshape(hr // 2, wr // 2)
        src_v = planes[hr:].reshape(-1)[qr:].reshape(hr // 2, wr // 2)
        out = np.empty((h * 3 // 2, w), np.uint8)
        Y = out[:h]
        U = out[h:].reshape(-1)[:q].reshape(h // 2, w // 2)
        V = out[h:].reshape(-1)[q:].reshape(h // 2, w // 2)
        if m.y is not None and m.uv is not None:
            cv2.remap(src_y, m.y[0], m.y[1], cv2.INTER_LINEAR, dst=Y)
            cv2.remap(src_u, m.uv[0], m.uv[1], cv2.INTER_LINEAR, dst=U)
            cv2.remap(src_v, m.uv[0], m.uv[1], cv2.INTER_LINEAR, dst=V)
        else:
            out[:] = planes
        e = self.config.effects
        fx, fy = m.model.fx, m.model.fy
        wy, wx = float(self._rate[1]), float(self._rate[0])  # about the camera's y (down) and x (right)
        if e.rolling_shutter != "off":
            t_ro = _READOUT_S[e.rolling_shutter]
            kx = fx * wy * t_ro / h  # px of horizontal shift per row (rows later in time)
            ky = fy * wx * t_ro / h
            if abs(kx) * h / 2 >= 0.5 or abs(ky) * h / 2 >= 0.5:
                self._shear(Y, kx, ky, h)
                self._shear(U, kx, ky, h // 2)
                self._shear(V, kx, ky, h // 2)
        if e.motion_blur != "off":
            t_e = _EXPOSURE_S[e.motion_blur]
            lx, ly = abs(fx * wy * t_e), abs(fy * wx * t_e)
            kx, ky = int(round(lx)), int(round(ly))
            if kx >= 2 or ky >= 2:
                ksize = (max(1, kx), max(1, ky))
                cv2.blur(Y, ksize, dst=Y)
                kc = (max(1, kx // 2), max(1, ky // 2))
                if kc != (1, 1):
                    cv2.blur(U, kc, dst=U)
                    cv2.blur(V, kc, dst=V)
        gain = 1.0
        if e.auto_exposure != "off":
            tau, g0, g1, bias = _AE[e.auto_exposure]
            mean = float(Y[::8, ::8].mean())
            target = min(g1, max(g0, bias * AE_TARGET_Y / max(mean, 1.0)))
            if self._gain is None:
                self._gain = target  # settled at power-on
            else:
                self._gain += self._lag(tau) * (target - self._gain)
            gain = self._gain
        if e.vignetting != "off" or gain != 1.0:
            cv2.multiply(Y, self._vignette_map(scale, e.vignetting, m), dst=Y, scale=gain / 255.0)
        if e.white_balance != "off":
            du, dv, sat, grey = _WB[e.white_balance]
            tau = _AE[e.auto_exposure][0] if e.auto_exposure != "off" else 0.4
            mu, mv = float(U[::4, ::4].mean()) - 128.0, float(V[::4, ::4].mean()) - 128.0
            a = self._lag(tau) if self._t_s is not None and self._dt > 0 else 1.0
            cu, cv_ = self._wb
            cu += a * (-grey * mu - cu)
            cv_ += a * (-grey * mv - cv_)
            self._wb = (cu, cv_)
            i = np.arange(256, dtype=np.float32) - 128.0
            for plane, d, c in ((U, du, cu), (V, dv, cv_)):
                lut = np.clip(128.0 + sat * (i + c) + d + 0.5, 0, 255).astype(np.uint8)
                cv2.LUT(plane, lut, dst=plane)
        if e.noise != "off":
            bank = self._noise_bank(w, h, _NOISE[e.noise])
            pos, neg = bank[int(self._rng.integers(0, len(bank)))]
            cv2.add(out, pos, dst=out)
            cv2.subtract(out, neg, dst=out)
        return out

    @staticmethod
    def _shear(plane: U8, kx: float, ky: float, rows: int) -> None:
        """Rolling shutter, first order: row r is read (r/rows − 1/2)·t_readout after the middle row, when
        the scene has moved by −f·ω·that time: content at (x, y) came from (x + kx·(y − c), y + ky·(y − c))."""
        c = (rows - 1) / 2
        s = plane.shape[0] / rows  # the chroma planes: the same shear per output row pair
        M = np.array([[1.0, kx * s, -kx * s * c], [0.0, 1.0 + ky * s, -ky * s * c]], np.float32)
        src = plane.copy()
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        cv2.warpAffine(
            src, M, (plane.shape[1], plane.shape[0]), dst=plane, flags=flags, borderMode=cv2.BORDER_REPLICATE
        )

    def _vignette_map(self, scale: float, strength: str, m: LensMaps) -> U8:
        key = (scale, strength)
        v = self._vignette.get(key)
        if v is None:
            a = _VIGNETTE.get(strength, 0.0)
            v = self._vignette[key] = np.clip(255.0 * (1.0 - a * m.r2) + 0.5, 0, 255).astype(np.uint8)
        return v

    def _noise_bank(self, w: int, h: int, sigma: float) -> list[tuple[U8, U8]]:
        bank = self._noise.get((w, h))
        if bank is None:
            rng = np.random.default_rng(self._bank_seed)
            bank = []
            for _ in range(NOISE_BANK):
                n = np.empty((h * 3 // 2, w), np.float32)
                n[:h] = rng.normal(0.0, sigma, (h, w))
                n[h:] = rng.normal(0.0, sigma / 2, (h // 2, w))
                q = np.rint(n).astype(np.int16)
                bank.append((np.clip(q, 0, 255).astype(np.uint8), np.clip(-q, 0, 255).astype(np.uint8)))
            self._noise[(w, h)] = bank
        return bank


def i420_to_rgb(planes: U8) -> U8:
    """RGB of I420 planes (BT.601, limited range: what the H.264 decoder hands drone_link)."""
    out: U8 = np.asarray(cv2.cvtColor(planes, cv2.COLOR_YUV2RGB_I420), np.uint8)
    return out


def with_effects(config: DroneCameraConfig, **strengths: str) -> DroneCameraConfig:
    """The config with some effects' strengths replaced (names of :class:`CameraEffects`' fields)."""
    return replace(config, effects=replace(config.effects, **strengths))  # type: ignore[arg-type]
