"""World reset over the bus: SimControl RESET(seed) rebuilds the world as the lock-step evaluation
builds it (drone "0" seated by hand with the seed's placement error), on two real Zenoh sessions."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from resight.bus import keys
from resight.bus.channels import RingChannel
from resight.bus.node import Node
from resight.geometry import pose_to_T, yaw_of
from resight.v1 import common_pb2, rover_pb2, sim_pb2
from resight_sim.lockstep import SimConfig, Simulation
from resight_sim.service import SimService
from resight_sim.settings import SimSettings

pytestmark = pytest.mark.slow

# drone 0 after Simulation(SimConfig(seed=5)).seat_by_hand("0", 5): x, y, z (m), yaw (rad)
SEAT5 = (0.0660529, 0.0046572, 0.2605, 0.0156932)


def _xyz_yaw(T: npt.NDArray[np.float64]) -> tuple[float, float, float, float]:
    return float(T[0, 3]), float(T[1, 3]), float(T[2, 3]), yaw_of(T)


def test_seat_by_hand_is_the_seeded_placement() -> None:
    sim = Simulation(SimConfig(seed=5))
    T_base_body = sim.seat_by_hand("0", 5)
    assert sim.t_s == pytest.approx(1 / 15)
    assert _xyz_yaw(sim.drone("0").T_world_body) == pytest.approx(SEAT5, abs=1e-6)
    assert np.allclose(sim.rover.T_world_base @ T_base_body, sim.drone("0").T_world_body, atol=1e-9)
    with pytest.raises(ValueError, match="seed"):
        sim.seat_by_hand("0", -1)


class _Truth:
    """The newest truth pose of drone 0 and of the rover, with their stamps."""

    def __init__(self, node: Node) -> None:
        self.prefix = node.settings.key_prefix
        self.lock = threading.Lock()
        self.latest: dict[str, sim_pb2.TruthPose] = {}
        node.subscribe(keys.SIM_TRUTH_ALL, sim_pb2.TruthPose, self._on, channel=RingChannel(1000))

    def _on(self, m: sim_pb2.TruthPose, key: str) -> None:
        kind, _ = keys.parse_truth(key, self.prefix)
        with self.lock:
            self.latest[kind] = m

    def after(self, kind: str, stamp_ns: int, timeout_s: float = 10.0) -> sim_pb2.TruthPose:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            with self.lock:
                m = self.latest.get(kind)
            if m is not None and m.header.stamp_ns > stamp_ns:
                return m
            time.sleep(0.02)
        raise AssertionError(f"no {kind} truth after stamp {stamp_ns}")


def _control(node: Node, kind: int, seed: int) -> sim_pb2.SimControlAck:
    req = sim_pb2.SimControl(
        header=common_pb2.Header(stamp_ns=time.time_ns()),
        request_id=f"r{seed}",
        kind=kind,  # type: ignore[arg-type]
        seed=seed,
    )
    return node.request(keys.sim_control(), req, sim_pb2.SimControlAck, timeout_s=30.0)


def test_reset_over_the_bus(make_node: Callable[..., Node], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RESIGHT_RUN_DIR", str(tmp_path))
    client = make_node()
    truth = _Truth(client)
    frames: list[rover_pb2.RgbdFrame] = []
    client.subscribe(keys.sim_camera("0"), rover_pb2.RgbdFrame, lambda m, _k: frames.append(m))
    service = SimService(make_node(), SimSettings(tello_port=0, drone_render_hz=2.0, serial=False, camera_hz=5.0))
    service.start()
    try:
        first = truth.after("drone", 0)
        assert pose_to_T(first.T_world_body)[0, 3] == pytest.approx(0.0365, abs=1e-6)  # the nominal seat
        RESET = sim_pb2.SimControl.KIND_RESET
        poses = []
        for _ in range(2):
            ack = _control(client, RESET, 5)
            assert ack.accepted and not ack.error and ack.request_id == "r5"
            assert 0.0 < ack.sim_time_s < 1.0  # the new world's clock
            m = truth.after("drone", ack.header.stamp_ns - 1)
            poses.append(_xyz_yaw(pose_to_T(m.T_world_body)))
            rover = truth.after("rover", ack.header.stamp_ns - 1)
            assert _xyz_yaw(pose_to_T(rover.T_world_body)) == pytest.approx((0.0, 0.0, 0.0, 0.0), abs=1e-9)
            assert not m.flying
        expected = Simulation(SimConfig(seed=5))
        expected.seat_by_hand("0", 5)
        assert poses[0] == pytest.approx(_xyz_yaw(expected.drone("0").T_world_body), abs=1e-6)
        assert poses[0] == pytest.approx(SEAT5, abs=1e-6)
        assert poses[1] == pytest.approx(poses[0], abs=1e-9)  # a second reset: the same world again
        # bad input: named in the error, the world stays
        bad_kind = _control(client, sim_pb2.SimControl.KIND_UNSPECIFIED, 3)
        assert not bad_kind.accepted and "KIND_UNSPECIFIED" in bad_kind.error
        unknown = _control(client, 7, 3)
        assert not unknown.accepted and "kind 7" in unknown.error
        negative = _control(client, RESET, -2)
        assert not negative.accepted and "seed" in negative.error and "-2" in negative.error
        assert service.seed == 5 and service.resets == 2
        # the camera and the truth keep streaming, stamps only ever grow
        n = len(frames)
        t_end = time.monotonic() + 10.0
        while len(frames) < n + 2 and time.monotonic() < t_end:
            time.sleep(0.05)
        assert len(frames) >= n + 2
        stamps = [f.header.stamp_ns for f in frames]
        assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
        assert _xyz_yaw(pose_to_T(truth.after("drone", frames[-1].header.stamp_ns).T_world_body)) == pytest.approx(
            SEAT5, abs=1e-6
        )
    finally:
        service.close()


def test_first_world_seated_by_hand(make_node: Callable[..., Node]) -> None:
    service = SimService(make_node(), SimSettings(seed=5, seat_by_hand=True, serial=False, tello_port=0))
    T = service.sim.drone("0").T_world_body
    assert _xyz_yaw(T) == pytest.approx(SEAT5, abs=1e-6)
    assert math.isclose(service.sim.t_s, 1 / 15)
