"""The dashboard's bus side (the bridge between Zenoh and the page's hub).

- :mod:`.bus`: :class:`Bridge`, the subscriptions, the latest state, the render and map loops;
- :mod:`.state`: its small pieces of state (trajectories, services and streams seen, rate gates);
- :mod:`.wire`: what goes to the browser (JSON items, binary frames, messages as JSON).
"""

from resight_dashboard.bridge.bus import STATE_FRESH_S, Bridge
from resight_dashboard.bridge.state import GatedRing, RateGate, ServiceRow, StreamSeen, Trajectory
from resight_dashboard.bridge.wire import finite, frame_bytes, json_item, parse_frame, to_dict

__all__ = [
    "STATE_FRESH_S",
    "Bridge",
    "GatedRing",
    "RateGate",
    "ServiceRow",
    "StreamSeen",
    "Trajectory",
    "finite",
    "frame_bytes",
    "json_item",
    "parse_frame",
    "to_dict",
]
