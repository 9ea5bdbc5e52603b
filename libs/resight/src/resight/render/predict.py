"""Predictive scene generation and feature trajectory prediction (paper II.C, Fig. 4 and 7).

Motions are sampled as sequences of body poses ``T_world_body`` (body x forward, y left, z up);
a camera rigidly mounted at ``T_body_camera`` (default: looking along body x, at the origin)
sees ``T_world_camera = T_world_body @ T_body_camera``.

- :func:`rover_motion`: a differential-drive plan (drive ``distance_m`` then rotate ``rotation_rad``,
  or both at once along an arc).
- :func:`drone_motion`: a Tello-like position-control move (accelerate / cruise / decelerate) with
  attitude = α · moving average of acceleration (pitch for forward/back, roll for left/right).
- :func:`predict_view`: the rendered view at the end of a planned motion (the scene after moving).
- :func:`feature_tracks`: pixel tracks of known 3-D points along a motion — the initial guess for
  tracking; optionally occlusion-checked against rendered views.

Example::

    from resight.render import predict
    bodies = predict.rover_motion(T_world_base, distance_m=0.5, rotation_rad=0.3, steps=10)
    cams = predict.camera_path(bodies, T_base_camera)
    tracks = predict.feature_tracks(points_world, cams, intr)     # tracks.uv[s, i] = (u, v) pixels
    view_after = predict.predict_view(pmap, cams[-1], intr)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from resight.geometry import R_BODY_CAMERA, inv_T, make_T, rot_z, rpy_to_R
from resight.render.core import View, render
from resight.render.pointmap import F64, PointMap
from resight.v1 import common_pb2

DroneMove = Literal["forward", "back", "left", "right", "up", "down", "cw", "ccw"]

_DIRS: dict[str, tuple[float, float, float]] = {
    "forward": (1.0, 0.0, 0.0),
    "back": (-1.0, 0.0, 0.0),
    "left": (0.0, 1.0, 0.0),
    "right": (0.0, -1.0, 0.0),
    "up": (0.0, 0.0, 1.0),
    "down": (0.0, 0.0, -1.0),
}


def default_T_body_camera() -> F64:
    """A camera at the body origin looking along body x (OpenCV axes)."""
    return make_T(R_BODY_CAMERA, (0.0, 0.0, 0.0))


def camera_path(T_world_body: npt.NDArray[np.float64], T_body_camera: F64 | None = None) -> npt.NDArray[np.float64]:
    """(S, 4, 4) camera poses of (S, 4, 4) body poses."""
    Tbc = default_T_body_camera() if T_body_camera is None else np.asarray(T_body_camera, np.float64)
    return np.asarray(T_world_body, np.float64) @ Tbc


def rover_motion(
    T_world_base: F64,
    *,
    distance_m: float = 0.0,
    rotation_rad: float = 0.0,
    steps: int = 10,
    arc: bool = False,
) -> npt.NDArray[np.float64]:
    """(steps + 1, 4, 4) base poses along a planned rover motion, first = ``T_world_base``.

    ``arc=False``: drive ``distance_m`` straight along body x, then turn ``rotation_rad`` on the
    spot (counter-clockwise seen from above), steps split in proportion. ``arc=True``: both at
    once at constant curvature.
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    T0 = np.asarray(T_world_base, np.float64)
    out = np.empty((steps + 1, 4, 4))
    s = np.linspace(0.0, 1.0, steps + 1)
    for k, f in enumerate(s):
        if arc:
            th = rotation_rad * f
            d = distance_m * f
            if abs(rotation_rad) < 1e-9:
                dx, dy = d, 0.0
            else:
                r = distance_m / rotation_rad
                dx, dy = r * np.sin(th), r * (1.0 - np.cos(th))
            rel = make_T(rot_z(th), (dx, dy, 0.0))
        else:
            lin = abs(distance_m)
            ang = abs(rotation_rad) * 0.3  # a metre of driving ~ as many steps as 3.3 rad of turning
            split = lin / (lin + ang) if lin + ang > 0 else 1.0
            if f <= split and split > 0:
                rel = make_T(np.eye(3), (distance_m * f / split, 0.0, 0.0))
            else:
                g = (f - split) / (1.0 - split) if split < 1.0 else 1.0
                rel = make_T(rot_z(rotation_rad * g), (distance_m, 0.0, 0.0))
        out[k] = T0 @ rel
    return out


@dataclass(frozen=True)
class DroneModel:
    """Position-control locomotion (paper III.A): trapezoidal speed, attitude = α · MA(accel)."""

    speed_mps: float = 0.5  # cruise speed of a translation
    accel_mps2: float = 1.0  # acceleration and deceleration
    yaw_rate_radps: float = 1.0  # cruise yaw rate of a rotation
    yaw_accel_radps2: float = 2.0
    alpha_rad_per_mps2: float = 0.08  # tilt per m/s² of (smoothed) acceleration
    smooth_s: float = 0.3  # moving-average window of the acceleration
    dt_s: float = 0.05


def _trapezoid(total: float, vmax: float, amax: float, dt: float) -> tuple[npt.NDArray[np.float64], F64, F64]:
    """(t, s, a): time samples, travelled amount and acceleration of a trapezoidal profile."""
    total = abs(total)
    if total == 0.0:
        z = np.zeros(1)
        return z, z.copy(), z.copy()
    ta = vmax / amax
    if amax * ta * ta >= total:  # triangular: never reaches vmax
        ta = float(np.sqrt(total / amax))
        vmax = amax * ta
        tc = 0.0
    else:
        tc = (total - amax * ta * ta) / vmax
    T = 2 * ta + tc
    t = np.arange(0.0, T + dt, dt)
    t[-1] = min(t[-1], T)
    s = np.where(
        t < ta,
        0.5 * amax * t**2,
        np.where(
            t < ta + tc,
            0.5 * amax * ta**2 + vmax * (t - ta),
            total - 0.5 * amax * np.maximum(T - t, 0.0) ** 2,
        ),
    )
    a = np.where(t < ta, amax, np.where(t < ta + tc, 0.0, -amax))
    return t, s, a


def drone_motion(
    T_world_body: F64, move: DroneMove, amount: float, model: DroneModel | None = None
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(t_s, poses): body poses of one Tello-style action sampled every ``model.dt_s``.

    ``move`` in forward/back/left/right/up/down (``amount`` metres, ≥ 0) or cw/ccw (``amount``
    radians, ≥ 0). Translations tilt the body: forward acceleration pitches the nose down,
    leftward acceleration rolls left, by α · moving average of the acceleration.
    """
    mdl = model or DroneModel()
    if amount < 0:
        raise ValueError(f"amount must be >= 0 (direction comes from move), got {amount}")
    T0 = np.asarray(T_world_body, np.float64)
    yaw0 = float(np.arctan2(T0[1, 0], T0[0, 0]))
    p0 = T0[:3, 3]
    if move in ("cw", "ccw"):
        t, s, _ = _trapezoid(amount, mdl.yaw_rate_radps, mdl.yaw_accel_radps2, mdl.dt_s)
        sign = 1.0 if move == "ccw" else -1.0
        poses = np.stack([make_T(rot_z(yaw0 + sign * si), p0) for si in s])
        return t, poses
    if move not in _DIRS:
        raise ValueError(f"unknown drone move {move!r}")
    t, s, a = _trapezoid(amount, mdl.speed_mps, mdl.accel_mps2, mdl.dt_s)
    win = max(1, int(round(mdl.smooth_s / mdl.dt_s)))
    a_s = np.convolve(np.concatenate([np.zeros(win - 1), a]), np.ones(win) / win, mode="valid")
    d = np.array(_DIRS[move])
    Ryaw = rot_z(yaw0)
    poses = np.empty((t.size, 4, 4))
    for k in range(t.size):
        pitch = mdl.alpha_rad_per_mps2 * a_s[k] * d[0]  # nose down when accelerating forward
        roll = -mdl.alpha_rad_per_mps2 * a_s[k] * d[1]  # roll left when accelerating left
        poses[k] = make_T(rpy_to_R(roll, pitch, yaw0), p0 + Ryaw @ (d * s[k]))
    return t, poses


def predict_view(
    pmap: PointMap, T_world_camera_after: F64, intr: common_pb2.CameraIntrinsics, **render_kwargs: object
) -> View:
    """Predictive scene generation: what the camera will see at the end of a planned motion."""
    return render(pmap, T_world_camera_after, intr, **render_kwargs)  # type: ignore[arg-type]


@dataclass
class Tracks:
    """Pixel tracks of N points over S poses: ``uv`` (S, N, 2) pixels (NaN when not visible),
    ``depth_m`` (S, N) camera z, ``visible`` (S, N) in front, inside the image and (when views
    were given) not occluded."""

    uv: npt.NDArray[np.float64]
    depth_m: npt.NDArray[np.float64]
    visible: npt.NDArray[np.bool_]


def project(
    points_world: npt.ArrayLike, T_world_camera: F64, intr: common_pb2.CameraIntrinsics
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(uv (N, 2), z (N,)) of world points seen from one camera pose."""
    P = np.asarray(points_world, np.float64).reshape(-1, 3)
    Tcw = inv_T(np.asarray(T_world_camera, np.float64))
    pc = P @ Tcw[:3, :3].T + Tcw[:3, 3]
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([intr.fx * pc[:, 0] / z + intr.cx, intr.fy * pc[:, 1] / z + intr.cy], axis=1)
    return uv, z


def feature_tracks(
    points_world: npt.ArrayLike,
    T_world_camera: Sequence[F64] | npt.NDArray[np.float64],
    intr: common_pb2.CameraIntrinsics,
    *,
    views: Sequence[View] | None = None,
    occlusion_tol_m: float = 0.05,
    near_m: float = 0.05,
) -> Tracks:
    """Where each 3-D point appears in the image at each pose of a planned motion (Fig. 4, 7).

    ``views`` (one rendered view per pose, e.g. from :func:`resight.render.render_batch`) turn on
    the occlusion test: a point is hidden where the rendered depth is nearer than its own depth
    by more than ``occlusion_tol_m``.
    """
    poses = np.asarray(T_world_camera, np.float64).reshape(-1, 4, 4)
    P = np.asarray(points_world, np.float64).reshape(-1, 3)
    if views is not None and len(views) != poses.shape[0]:
        raise ValueError(f"got {len(views)} views for {poses.shape[0]} poses")
    S, N = poses.shape[0], P.shape[0]
    uv = np.full((S, N, 2), np.nan)
    depth = np.zeros((S, N))
    vis = np.zeros((S, N), bool)
    for s in range(S):
        uvs, z = project(P, poses[s], intr)
        inside = (
            (z > near_m)
            & (uvs[:, 0] >= -0.5)
            & (uvs[:, 0] < intr.width - 0.5)
            & (uvs[:, 1] >= -0.5)
            & (uvs[:, 1] < intr.height - 0.5)
        )
        if views is not None and np.any(inside):
            idx = np.flatnonzero(inside)
            ui = np.clip(np.rint(uvs[idx, 0]).astype(int), 0, intr.width - 1)
            vi = np.clip(np.rint(uvs[idx, 1]).astype(int), 0, intr.height - 1)
            dr = views[s].depth_m[vi, ui]
            hidden = (dr > 0) & (dr < z[idx] - occlusion_tol_m)
            inside[idx[hidden]] = False
        uv[s, inside] = uvs[inside]
        depth[s] = z
        vis[s] = inside
    return Tracks(uv=uv, depth_m=depth, visible=vis)
