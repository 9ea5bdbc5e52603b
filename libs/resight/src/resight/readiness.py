"""Is the stack ready for a mission, and what is it still waiting for? Pure: what was heard in, names out.

The mission refuses a START until it has what its pre-flight needs (``resight_mission.machine``'s
refusal and the pipeline's video check): a map with points, a frame of the drone's video, fresh drone
state, and the rover's pose for the deck. A stack coming up gets them one by one within about 20 s of
its first answer; :func:`waiting_for` names the ones still missing, from what any client can hear on
the bus (heartbeats, map stats, drone state, rover pose), so ``resight status`` and the dashboard's
header say the same thing. The mission's own refusal stays the authority; this is its forecast.
"""

from __future__ import annotations

from dataclasses import dataclass, field

# services the mission's START needs alive (the others only improve it)
MISSION_SERVICES = ("mission", "drone_link", "tracker", "map_store", "rover_sensing")


@dataclass
class Heard:
    """What was heard on the bus."""

    alive: set[str] = field(default_factory=set)  # services with a liveliness token or a heartbeat
    map_points: int | None = None  # the latest MapStats.points (None: no map stats heard)
    video_frames: dict[str, int] = field(default_factory=dict)  # drone id → frames drone_link has sent
    fresh_state: set[str] = field(default_factory=set)  # drones with a non-stale DroneState
    flying: set[str] = field(default_factory=set)
    rover_pose: set[str] = field(default_factory=set)  # rovers with a pose


def waiting_for(h: Heard, drone_id: str = "0", rover_id: str = "0") -> list[str]:
    """What drone ``drone_id``'s mission still waits for, in the order it usually arrives ([] = ready)."""
    out = [f"service {s}" for s in MISSION_SERVICES if s not in h.alive]
    if h.map_points is None:
        out.append("map stats (no map store heard)")
    elif h.map_points <= 0:
        out.append("map points (the map is empty)")
    if h.video_frames.get(drone_id, 0) <= 0:
        out.append(f"a video frame of drone {drone_id}")
    if drone_id not in h.fresh_state:
        out.append(f"drone {drone_id} state")
    if rover_id not in h.rover_pose:
        out.append(f"rover {rover_id} pose")
    if drone_id in h.flying:
        out.append(f"drone {drone_id} on the ground (it is flying)")
    return out


# The mission's refusals that a stack still coming up gives (resight_mission: machine.refusal, the
# pipeline's video check); a client may ask again while it gets one of these.
NOT_READY = ("no map yet", "no drone video frame", "drone link silent")


def not_ready(refusal: str) -> bool:
    """Whether a refusal says an input has not arrived yet (asking again later may succeed)."""
    return refusal.startswith(NOT_READY)


def video_frames(rates: list[tuple[str, bool, int]], drone_key: str) -> int:
    """Frames sent on ``drone_key`` according to a heartbeat's rates ``(key, outgoing, count)``."""
    return sum(count for key, outgoing, count in rates if outgoing and key.endswith(drone_key))


def summary(waiting: list[str]) -> str:
    """One line for an operator."""
    return "ready for a mission" if not waiting else "not ready for a mission: waiting for " + ", ".join(waiting)
