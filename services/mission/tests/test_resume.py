"""The mission service survives its process: a checkpoint on disk is taken over by a new service (same
mission id, same state), a too old one ends the mission with the reason, a broken one is kept aside and
named. (The machine's restore in every state: test_machine.py.)"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator

import pytest
from resight import paths
from resight.bus import keys
from resight.bus.node import Node
from resight.testing.bus import wait_until
from resight.v1 import mission_pb2
from resight_mission.machine import MissionMachine
from resight_mission.service import MissionService
from resight_mission.settings import MissionSettings


@pytest.fixture
def svc_factory(make_node: Callable[..., Node]) -> Iterator[Callable[..., MissionService]]:
    made: list[MissionService] = []

    def make(**kw: object) -> MissionService:
        s = MissionService(make_node(), MissionSettings(rate_hz=20.0, **kw))  # type: ignore[arg-type]
        s.start()
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()


def checkpoint_of(state: str, mission_id: str, saved_ns: int) -> dict[str, object]:
    snap = MissionMachine().snapshot()
    snap["state"] = state
    snap["plan"] = [[1.3, 0.0, 1.5, 0.0, True]]
    return {"version": 1, "drone_id": "0", "mission_id": mission_id, "rover_until": None, "machine": snap,
            "saved_ns": saved_ns}  # fmt: skip


def test_a_new_service_takes_over_the_mission_of_a_checkpoint(
    svc_factory: Callable[..., MissionService], make_node: Callable[..., Node]
) -> None:
    path = paths.run_dir() / "mission-0.json"
    path.write_text(json.dumps(checkpoint_of("EXPLORE", "abc123", time.time_ns())))
    seen: list[mission_pb2.MissionStatus] = []
    make_node().subscribe(keys.MISSION_STATUS, mission_pb2.MissionStatus, lambda m, _k: seen.append(m))
    svc = svc_factory()
    assert svc.resumed == "abc123"
    assert wait_until(lambda: any(m.mission_id == "abc123" for m in seen), 5.0)
    m = next(m for m in seen if m.mission_id == "abc123")
    assert m.state == "EXPLORE" and m.active
    # nothing heard yet: the restored mission waits for fresh inputs (resume_grace_s), then, none having
    # come, its failsafes take over: no pose → hover and re-acquire (not a landing for a silent link)
    assert svc.status().state == "EXPLORE"
    assert wait_until(lambda: svc.status().state != "EXPLORE", 6.0)
    assert svc.status().state == "HOVER_REACQUIRE"


def test_a_checkpoint_saved_too_long_ago_ends_the_mission_with_the_reason(
    svc_factory: Callable[..., MissionService],
) -> None:
    path = paths.run_dir() / "mission-0.json"
    path.write_text(json.dumps(checkpoint_of("RETURN", "old456", time.time_ns() - 60_000_000_000)))
    svc = svc_factory(resume_within_s=10.0)
    assert svc.resumed == ""
    st = svc.status()
    assert st.mission_id == "old456" and st.state == "FAILED" and not st.active
    assert "down 60 s" in st.reason


def test_a_broken_checkpoint_is_kept_aside_and_the_service_starts_clean(
    svc_factory: Callable[..., MissionService],
) -> None:
    path = paths.run_dir() / "mission-0.json"
    path.write_text('{"version": 1, "drone_id": "0", "machine": {"state": 7}}')
    svc = svc_factory()
    assert svc.status().state == "IDLE" and svc.resumed == ""
    assert (paths.run_dir() / "mission-0.bad.json").exists()
    # and it writes its own from then on
    assert wait_until(lambda: path.exists() and json.loads(path.read_text())["machine"]["state"] == "IDLE", 5.0)


def test_the_last_touchdown_survives_a_restart(svc_factory: Callable[..., MissionService]) -> None:
    """Where the drone landed last (the next pre-flight's nominal seat) is in the checkpoint too."""
    import numpy as np
    from resight import geometry

    snap = checkpoint_of("LANDED", "done789", time.time_ns())
    T = geometry.make_T(geometry.rot_z(0.05), (-0.02, 0.01, 0.2))
    snap["touchdown_in_base"] = T.ravel().tolist()
    (paths.run_dir() / "mission-0.json").write_text(json.dumps(snap))
    svc = svc_factory()
    assert svc.pipeline.touchdown_in_base is not None
    np.testing.assert_allclose(svc.pipeline.touchdown_in_base, T)
    assert svc.pipeline.snapshot()["touchdown_in_base"] == T.ravel().tolist()
