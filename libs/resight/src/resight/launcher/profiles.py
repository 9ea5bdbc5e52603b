"""Which services exist, how each is started, and which run in each profile.

A service joins a profile by being listed here; it is started only once its package is
installed (``python -m <module>`` resolvable), so profiles can name services that later work adds.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field


@dataclass(frozen=True)
class ServiceSpec:
    name: str
    module: str  # started as ``python -m <module>``
    env: dict[str, str] = field(default_factory=dict)

    def available(self) -> bool:
        try:
            return importlib.util.find_spec(f"{self.module}.__main__") is not None
        except ModuleNotFoundError:
            return False


SERVICES: dict[str, ServiceSpec] = {
    s.name: s
    for s in (
        ServiceSpec("sim", "resight_sim"),
        ServiceSpec("rover_sensing", "resight_rover_sensing"),
        ServiceSpec("map_store", "resight_map_store"),
        ServiceSpec("renderer", "resight_renderer"),
        ServiceSpec("drone_link", "resight_drone_link"),
        ServiceSpec("tracker", "resight_tracker"),
        ServiceSpec("mission", "resight_mission"),
        ServiceSpec("dashboard", "resight_dashboard"),
        ServiceSpec("foxglove_bridge", "resight_foxglove_bridge"),
    )
}

PROFILES: dict[str, tuple[str, ...]] = {
    # everything on one machine, on the simulator
    "sim": (
        "sim",
        "rover_sensing",
        "map_store",
        "renderer",
        "drone_link",
        "tracker",
        "mission",
        "dashboard",
        "foxglove_bridge",
    ),
    # the rover computer next to real hardware: sensing, the drone link and the tracker
    "rover": ("rover_sensing", "drone_link", "tracker", "mission"),
    # a ground station taking the heavy parts off the rover
    "ground": ("map_store", "renderer", "dashboard", "foxglove_bridge"),
}


def profile_services(profile: str) -> list[ServiceSpec]:
    """Specs of a profile's services; raises ValueError naming an unknown profile."""
    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r} (choose from {', '.join(PROFILES)})")
    return [SERVICES[name] for name in PROFILES[profile]]
