"""The one module that builds resight's Zenoh keys.

Keys say *where* a message belongs; the encoding says *what* it is. Every key lives under
``resight/``. No other module may format a key string: import the builder from here.
"""

from __future__ import annotations

import re

ROOT = "resight"
ALL = f"{ROOT}/**"

_ID = re.compile(r"^[A-Za-z0-9_.-]+$")


class KeyError_(ValueError):
    """An id that would make an invalid or ambiguous key."""


def is_id(value: str) -> bool:
    """Whether ``value`` can be a vehicle, service or instance id in a key."""
    return bool(_ID.match(value))


def _id(kind: str, value: str) -> str:
    if not _ID.match(value):
        raise KeyError_(f"invalid {kind} {value!r}: use letters, digits, '_', '-', '.'")
    return value


# --- rover -------------------------------------------------------------------------------
def rover_rgbd(rover_id: str) -> str:
    return f"{ROOT}/rover/{_id('rover id', rover_id)}/rgbd"


def rover_preview(rover_id: str) -> str:
    """The rover camera for viewers: ``RgbdFrame`` with JPEG colour and 16-bit PNG depth, scaled down and
    rate-limited by rover_sensing, made only while someone subscribes (what crosses a Wi-Fi link to a
    ground dashboard instead of 1.5 MB raw frames)."""
    return f"{ROOT}/rover/{_id('rover id', rover_id)}/preview"


def rover_odom(rover_id: str) -> str:
    return f"{ROOT}/rover/{_id('rover id', rover_id)}/odom"


def rover_pose(rover_id: str) -> str:
    return f"{ROOT}/rover/{_id('rover id', rover_id)}/pose"


def rover_cmd(rover_id: str) -> str:
    return f"{ROOT}/rover/{_id('rover id', rover_id)}/cmd"


def rover_detection(rover_id: str) -> str:
    return f"{ROOT}/rover/{_id('rover id', rover_id)}/detection"


def rover_reset(rover_id: str) -> str:
    """Query key: the rover was put back at a known pose (RoverReset → RoverResetAck)."""
    return f"{ROOT}/rover/{_id('rover id', rover_id)}/reset"


# --- drone -------------------------------------------------------------------------------
def drone_state(drone_id: str) -> str:
    return f"{ROOT}/drone/{_id('drone id', drone_id)}/state"


def drone_video(drone_id: str) -> str:
    return f"{ROOT}/drone/{_id('drone id', drone_id)}/video"


def drone_video_group(drone_id: str) -> str:
    """Query key: drone_link's ``DroneVideoGroup`` of a drone (``Header`` → the H.264 units since its last
    key frame), for a consumer joining the stream mid-group."""
    return f"{ROOT}/drone/{_id('drone id', drone_id)}/video/group"


def drone_video_latest(drone_id: str) -> str:
    """Query key: drone_link's newest ``DroneVideoFrame`` of a drone (``Header`` → the frame), for a
    consumer that needs one frame rather than the stream."""
    return f"{ROOT}/drone/{_id('drone id', drone_id)}/video/latest"


def drone_cmd(drone_id: str) -> str:
    return f"{ROOT}/drone/{_id('drone id', drone_id)}/cmd"


def drone_ack(drone_id: str) -> str:
    return f"{ROOT}/drone/{_id('drone id', drone_id)}/ack"


def drone_link(drone_id: str) -> str:
    return f"{ROOT}/drone/{_id('drone id', drone_id)}/link"


def drone_pose(drone_id: str) -> str:
    """The tracker's fused pose of a drone."""
    return f"{ROOT}/drone/{_id('drone id', drone_id)}/pose"


def drone_handover(drone_id: str) -> str:
    """The pre-flight's seat estimate the tracker starts a drone's track from."""
    return f"{ROOT}/drone/{_id('drone id', drone_id)}/handover"


# --- renderer and map --------------------------------------------------------------------
RENDER_VIEW = f"{ROOT}/render/view"
MAP_KEYFRAME = f"{ROOT}/map/keyframe"
MAP_QUERY = f"{ROOT}/map/query"
MAP_STATS = f"{ROOT}/map/stats"
MAP_CORRECTION = f"{ROOT}/map/correction"
MAP_RESET = f"{ROOT}/map/reset"  # query: forget every keyframe (MapReset → MapResetAck)

# --- mission -----------------------------------------------------------------------------
MISSION_CMD = f"{ROOT}/mission/cmd"
MISSION_STATUS = f"{ROOT}/mission/status"


# --- services ----------------------------------------------------------------------------
ALIVE_ALL = f"{ROOT}/alive/**"
HEALTH_ALL = f"{ROOT}/health/**"


def alive(service: str, instance: str) -> str:
    return f"{ROOT}/alive/{_id('service', service)}/{_id('instance', instance)}"


def health(service: str, instance: str) -> str:
    return f"{ROOT}/health/{_id('service', service)}/{_id('instance', instance)}"


def parse_alive(key: str) -> tuple[str, str]:
    """(service, instance) of a liveliness key."""
    parts = key.split("/")
    if len(parts) != 4 or parts[0] != ROOT or parts[1] != "alive":
        raise KeyError_(f"not a liveliness key: {key!r}")
    return parts[2], parts[3]


# --- simulator truth (read only by evaluation and the dashboard's truth overlay) ----------
SIM_TRUTH_ALL = f"{ROOT}/sim/truth/**"


def sim_truth(kind: str, vehicle_id: str) -> str:
    if kind not in ("rover", "drone"):
        raise KeyError_(f"invalid truth kind {kind!r}: rover or drone")
    return f"{ROOT}/sim/truth/{kind}/{_id('vehicle id', vehicle_id)}"


def sim_camera(rover_id: str) -> str:
    """Raw RGB-D frames of the simulated rover camera (the simulator's stand-in for a USB camera)."""
    return f"{ROOT}/sim/camera/{_id('rover id', rover_id)}"


def sim_control() -> str:
    """Query key of the simulator's control (reset, place vehicles, time scale)."""
    return f"{ROOT}/sim/control"


def with_prefix(prefix: str, key: str) -> str:
    """Re-root a key under a test prefix (``resight/...`` → ``{prefix}/resight/...``)."""
    return f"{prefix.rstrip('/')}/{key}" if prefix else key


# --- wildcards over vehicles (dashboard, recorder) -----------------------------------------
_VEHICLE_TOPICS = {
    "rover": ("rgbd", "preview", "odom", "pose", "cmd", "detection"),
    "drone": ("state", "video", "cmd", "ack", "link", "pose", "handover"),
}


def vehicle_any(kind: str, topic: str) -> str:
    """Key expression matching ``topic`` of every vehicle of ``kind`` (``resight/rover/*/rgbd``)."""
    if kind not in _VEHICLE_TOPICS or topic not in _VEHICLE_TOPICS[kind]:
        raise KeyError_(f"invalid vehicle topic {kind}/{topic}")
    return f"{ROOT}/{kind}/*/{topic}"


def parse_vehicle(key: str, prefix: str = "") -> tuple[str, str, str]:
    """(kind, id, topic) of a vehicle key such as ``resight/drone/0/state`` (after ``prefix``)."""
    if prefix:
        head = prefix.rstrip("/") + "/"
        if not key.startswith(head):
            raise KeyError_(f"key {key!r} is not under prefix {prefix!r}")
        key = key[len(head) :]
    parts = key.split("/")
    if len(parts) != 4 or parts[0] != ROOT or parts[1] not in _VEHICLE_TOPICS or not _ID.match(parts[2]):
        raise KeyError_(f"not a vehicle key: {key!r}")
    return parts[1], parts[2], parts[3]


def parse_truth(key: str, prefix: str = "") -> tuple[str, str]:
    """(kind, id) of a simulator truth key ``resight/sim/truth/{kind}/{id}`` (after ``prefix``)."""
    if prefix:
        head = prefix.rstrip("/") + "/"
        if not key.startswith(head):
            raise KeyError_(f"key {key!r} is not under prefix {prefix!r}")
        key = key[len(head) :]
    parts = key.split("/")
    if len(parts) != 5 or parts[:3] != [ROOT, "sim", "truth"] or parts[3] not in ("rover", "drone"):
        raise KeyError_(f"not a truth key: {key!r}")
    return parts[3], parts[4]


# --- test support (resight.testing.echo_service) ------------------------------------------
def echo(name: str, direction: str) -> str:
    """Input (``direction="in"``) or output (``"out"``) key of the echo test service ``name``."""
    if direction not in ("in", "out"):
        raise KeyError_(f"invalid echo direction {direction!r}: in or out")
    return f"{ROOT}/test/echo/{_id('echo name', name)}/{direction}"


def drone_cmd_sent(drone_id: str) -> str:
    """Each DroneCommand drone_link accepted, published the moment it goes to the drone (the tracker's
    locomotion model starts from it)."""
    return f"{ROOT}/drone/{_id('drone id', drone_id)}/cmd_sent"


def without_prefix(prefix: str, key: str) -> str:
    """Undo :func:`with_prefix`: ``{prefix}/resight/...`` → ``resight/...`` (unchanged without a prefix
    or when the key is not under it)."""
    head = prefix.rstrip("/") + "/" if prefix else ""
    return key[len(head) :] if head and key.startswith(head) else key
