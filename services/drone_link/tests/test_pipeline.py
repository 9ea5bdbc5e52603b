"""drone_link's pure composition: the drone's answer → the command's outcome and whether it flies."""

from __future__ import annotations

from resight.v1 import drone_pb2
from resight_drone_link import pipeline, safety

Outcome = drone_pb2.DroneCommandAck.Outcome


def test_an_answer_decides_the_outcome_and_the_flying_flag() -> None:
    up, down, fwd = safety.Plan("takeoff", 20.0), safety.Plan("land", 15.0), safety.Plan("forward 50", 12.0)
    assert pipeline.outcome_of(up, "ok", "ok", False) == (Outcome.OUTCOME_OK, "", True)
    assert pipeline.outcome_of(down, "ok", "ok", True) == (Outcome.OUTCOME_OK, "", False)
    assert pipeline.outcome_of(fwd, "ok", "ok", True) == (Outcome.OUTCOME_OK, "", True)
    # the Tello answers a command sent while its motors are off with "error Motor stop": it is down
    o, err, flying = pipeline.outcome_of(down, "error", "error Motor stop", True)
    assert (o, flying) == (Outcome.OUTCOME_FAILED, False) and "error Motor stop" in err
    o, err, flying = pipeline.outcome_of(fwd, "error", "error No valid imu", True)
    assert (o, flying) == (Outcome.OUTCOME_FAILED, True) and err == "'forward 50': drone answered 'error No valid imu'"
    o, err, flying = pipeline.outcome_of(down, "timeout", "no answer within 15.0 s", True)
    assert (o, err, flying) == (Outcome.OUTCOME_TIMEOUT, "'land': no answer within 15.0 s", True)
