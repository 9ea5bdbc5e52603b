"""`resight mission run` started early: it asks again while the mission refuses, saying what it waits
for and how long it still waits, and ends with the last refusal when the time is up."""

from __future__ import annotations

import threading
from collections.abc import Callable

import pytest
from resight.bus import keys
from resight.bus.node import Node
from resight.v1 import mission_pb2
from resight_mission.cli import Follower

NO_MAP = "no map yet: the rover has not reconstructed anything"
NO_VIDEO = "no drone video frame yet: the pre-flight needs the drone's camera"


def _mission(node: Node, answers: list[str]) -> list[mission_pb2.MissionCommand]:
    seen: list[mission_pb2.MissionCommand] = []
    lock = threading.Lock()

    def handler(cmd: mission_pb2.MissionCommand, _key: str) -> mission_pb2.MissionCommandAck:
        with lock:
            why = answers[min(len(seen), len(answers) - 1)]
            seen.append(cmd)
        return mission_pb2.MissionCommandAck(request_id=cmd.request_id, accepted=not why, error=why, mission_id="m3")

    node.queryable(keys.MISSION_CMD, mission_pb2.MissionCommand, handler)
    return seen


def _start() -> mission_pb2.MissionCommand:
    return mission_pb2.MissionCommand(request_id="r1", kind=mission_pb2.MissionCommand.KIND_START, drone_ids=["0"])


def test_run_waits_for_the_inputs_and_says_each_reason_once(
    make_node: Callable[..., Node], capsys: pytest.CaptureFixture[str]
) -> None:
    seen = _mission(make_node(), [NO_MAP, NO_MAP, NO_VIDEO, ""])
    ack, missing = Follower(make_node(), "").ask(_start(), wait_ready_s=30.0)
    assert ack is not None and ack.accepted and ack.mission_id == "m3" and missing == ""
    assert len(seen) == 4
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 2, lines
    assert lines[0].startswith("resight mission run: waiting up to ") and lines[0].endswith(f"for the stack: {NO_MAP}")
    assert lines[1].endswith(f"for the stack: {NO_VIDEO}")
    assert 0 <= int(lines[0].split("waiting up to ")[1].split(" s")[0]) <= 30  # the time left of the 30 s


def test_run_ends_with_the_last_refusal_when_the_wait_is_over(make_node: Callable[..., Node]) -> None:
    seen = _mission(make_node(), [NO_MAP])
    ack, _ = Follower(make_node(), "").ask(_start(), wait_ready_s=1.5)
    assert ack is not None and not ack.accepted
    assert ack.error == f"{NO_MAP} (still, after waiting 1.5 s)"
    assert len(seen) >= 1 and len({c.request_id for c in seen}) == 1  # the same request, asked again
