"""Rigid transforms, intrinsics and message <-> array conversions shared by every service.

Conventions: world z up, origin at the rover's start; camera frames OpenCV (x right, y down,
z forward); a pose ``T_a_b`` is a 4x4 matrix mapping b-coordinates to a-coordinates.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from resight.v1 import common_pb2

F64 = npt.NDArray[np.float64]

# Body frame of a vehicle: x forward, y left, z up. Its camera looks along body x.
# R_body_camera maps OpenCV camera axes (x right, y down, z forward) to body axes.
R_BODY_CAMERA: F64 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def make_T(R: F64, t: npt.ArrayLike) -> F64:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def inv_T(T: F64) -> F64:
    """Inverse of a rigid transform."""
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def skew(v: npt.ArrayLike) -> F64:
    """The cross-product matrix: ``skew(a) @ b == np.cross(a, b)``."""
    x, y, z = np.asarray(v, dtype=np.float64).reshape(3)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotation_angle(R: npt.ArrayLike) -> float:
    """The angle (rad, 0..π) of a rotation matrix: how far ``R`` turns, whatever the axis."""
    c = (float(np.trace(np.asarray(R, dtype=np.float64)[:3, :3])) - 1.0) / 2.0
    return math.acos(max(-1.0, min(1.0, c)))


def position_sigma_m(covariance_m2: npt.ArrayLike) -> float:
    """The σ of a position estimate: the square root of its 3 × 3 covariance's largest eigenvalue
    (the standard deviation along its worst direction), m. A covariance that is not 3 × 3 or not
    finite gives ∞. The one definition the tracker, the mission and the evaluations use."""
    P = np.asarray(covariance_m2, dtype=np.float64)
    if P.size != 9 or not np.all(np.isfinite(P)):
        return math.inf
    P = P.reshape(3, 3)
    return math.sqrt(max(0.0, float(np.max(np.linalg.eigvalsh((P + P.T) / 2)))))


def rot_z(yaw_rad: float) -> F64:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(pitch_rad: float) -> F64:
    c, s = math.cos(pitch_rad), math.sin(pitch_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_x(roll_rad: float) -> F64:
    c, s = math.cos(roll_rad), math.sin(roll_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rpy_to_R(roll_rad: float, pitch_rad: float, yaw_rad: float) -> F64:
    """Body-to-world rotation, z-y-x (yaw, then pitch, then roll)."""
    return rot_z(yaw_rad) @ rot_y(pitch_rad) @ rot_x(roll_rad)


def R_to_rpy(R: F64) -> tuple[float, float, float]:
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    roll = math.atan2(R[2, 1], R[2, 2])
    yaw = math.atan2(R[1, 0], R[0, 0])
    return roll, pitch, yaw


def yaw_of(T: F64) -> float:
    return math.atan2(T[1, 0], T[0, 0])


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def body_pose(x: float, y: float, z: float, yaw_rad: float, pitch_rad: float = 0.0, roll_rad: float = 0.0) -> F64:
    return make_T(rpy_to_R(roll_rad, pitch_rad, yaw_rad), (x, y, z))


def camera_from_body(T_world_body: F64, t_body_camera: npt.ArrayLike = (0.0, 0.0, 0.0)) -> F64:
    """T_world_camera of a forward-looking camera mounted at ``t_body_camera`` on the body."""
    return T_world_body @ make_T(R_BODY_CAMERA, t_body_camera)


def R_to_quat(R: F64) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix, w >= 0."""
    m = R
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    return x, y, z, w


def quat_to_R(x: float, y: float, z: float, w: float) -> F64:
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if n < 1e-12:
        raise ValueError("zero quaternion")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def T_to_pose(T: F64) -> common_pb2.Pose:
    qx, qy, qz, qw = R_to_quat(T[:3, :3])
    return common_pb2.Pose(
        position_m=common_pb2.Vec3(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
        orientation=common_pb2.Quaternion(x=qx, y=qy, z=qz, w=qw),
    )


def pose_to_T(pose: common_pb2.Pose) -> F64:
    """4x4 of a Pose message; raises ValueError on a zero or non-finite quaternion / position."""
    q, p = pose.orientation, pose.position_m
    vals = [q.x, q.y, q.z, q.w, p.x, p.y, p.z]
    if not all(math.isfinite(v) for v in vals):
        raise ValueError("pose has a non-finite value")
    if q.x == q.y == q.z == q.w == 0.0:
        raise ValueError("pose has a zero quaternion (singular rotation)")
    return make_T(quat_to_R(q.x, q.y, q.z, q.w), (p.x, p.y, p.z))


def vec3(v: npt.ArrayLike) -> common_pb2.Vec3:
    a = np.asarray(v, dtype=np.float64).reshape(3)
    return common_pb2.Vec3(x=float(a[0]), y=float(a[1]), z=float(a[2]))


def from_vec3(v: common_pb2.Vec3) -> F64:
    return np.array([v.x, v.y, v.z], dtype=np.float64)


# --- intrinsics ---------------------------------------------------------------------------
def K_of(intr: common_pb2.CameraIntrinsics) -> F64:
    return np.array([[intr.fx, 0.0, intr.cx], [0.0, intr.fy, intr.cy], [0.0, 0.0, 1.0]])


def intrinsics(width: int, height: int, fx: float, fy: float, cx: float, cy: float) -> common_pb2.CameraIntrinsics:
    return common_pb2.CameraIntrinsics(width=width, height=height, fx=fx, fy=fy, cx=cx, cy=cy)


def intrinsics_from_hfov(width: int, height: int, hfov_rad: float) -> common_pb2.CameraIntrinsics:
    f = (width / 2.0) / math.tan(hfov_rad / 2.0)
    return intrinsics(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)


def scaled_intrinsics(intr: common_pb2.CameraIntrinsics, s: float) -> common_pb2.CameraIntrinsics:
    """The same camera at ``s`` times the resolution (pixel centres stay pixel centres); a lens's
    distortion, on normalised coordinates, is the same at any scale and is kept."""
    out = intrinsics(
        round(intr.width * s),
        round(intr.height * s),
        intr.fx * s,
        intr.fy * s,
        (intr.cx + 0.5) * s - 0.5,
        (intr.cy + 0.5) * s - 0.5,
    )
    out.distortion_model = intr.distortion_model
    out.distortion.extend(intr.distortion)
    return out


def check_intrinsics(intr: common_pb2.CameraIntrinsics, max_side: int = 8192) -> None:
    """Raise ValueError naming what is absurd about a set of intrinsics."""
    if not (0 < intr.width <= max_side and 0 < intr.height <= max_side):
        raise ValueError(f"image size {intr.width}x{intr.height} outside 1..{max_side}")
    for name in ("fx", "fy", "cx", "cy"):
        v = getattr(intr, name)
        if not math.isfinite(v):
            raise ValueError(f"intrinsics {name} is not finite")
    if intr.fx <= 0 or intr.fy <= 0:
        raise ValueError(f"focal length must be positive (fx={intr.fx}, fy={intr.fy})")
    if not (-intr.width <= intr.cx <= 2 * intr.width and -intr.height <= intr.cy <= 2 * intr.height):
        raise ValueError(f"principal point ({intr.cx}, {intr.cy}) far outside the image")


# --- images -------------------------------------------------------------------------------
_DTYPES = {
    "rgb8": (np.uint8, 3),
    "bgr8": (np.uint8, 3),
    "mono8": (np.uint8, 1),
    "16UC1": (np.uint16, 1),
    "32FC1": (np.float32, 1),
    "32SC1": (np.int32, 1),
}


def image_msg(array: npt.NDArray[np.generic], encoding: str) -> common_pb2.Image:
    """An Image message of a raw array (H x W or H x W x C)."""
    if encoding not in _DTYPES:
        raise ValueError(f"unsupported raw image encoding {encoding!r}")
    dtype, channels = _DTYPES[encoding]
    a = np.ascontiguousarray(array, dtype=dtype)
    if a.ndim not in (2, 3) or (a.shape[2] if a.ndim == 3 else 1) != channels:
        raise ValueError(f"{encoding} image needs {channels} channel(s), got shape {a.shape}")
    h, w = a.shape[:2]
    return common_pb2.Image(width=w, height=h, encoding=encoding, step=w * channels * a.itemsize, data=a.tobytes())


def image_array(msg: common_pb2.Image) -> npt.NDArray[np.generic]:
    """The array of a raw Image message; raises ValueError when size and data disagree."""
    if msg.encoding in ("jpeg", "png"):
        import cv2

        buf = np.frombuffer(msg.data, np.uint8)
        try:
            img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if len(buf) else None
        except cv2.error:  # OpenCV refuses some garbage by raising (a header naming a picture too big)
            img = None
        if img is None:
            raise ValueError(f"undecodable {msg.encoding} image ({len(msg.data)} bytes)")
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        return np.asarray(img)
    if msg.encoding not in _DTYPES:
        raise ValueError(f"unsupported image encoding {msg.encoding!r}")
    dtype, channels = _DTYPES[msg.encoding]
    expected = msg.width * msg.height * channels * np.dtype(dtype).itemsize
    if len(msg.data) != expected or msg.width == 0 or msg.height == 0:
        raise ValueError(f"{msg.encoding} image {msg.width}x{msg.height} needs {expected} bytes, got {len(msg.data)}")
    a = np.frombuffer(msg.data, dtype=dtype)
    shape = (msg.height, msg.width, channels) if channels > 1 else (msg.height, msg.width)
    return a.reshape(shape)
