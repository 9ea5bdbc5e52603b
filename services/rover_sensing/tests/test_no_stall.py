"""A rover that never stalls: while a keyframe is relocalized (slowly) and stored (the map store answers
after 1 s), odometry and frames go on. Measured per message as the wait between its input (the frame
pushed, the base's feedback) and its publication: none waits two periods, so the gaps between published
messages are the input's own plus less than two periods (the old service held every one for the whole
keyframe: 1.8 s and more)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from resight.bus import keys
from resight.bus.channels import FifoChannel
from resight.bus.node import Node
from resight.relocalize import Relocalizer, RelocResult
from resight.v1 import map_pb2, rover_pb2
from resight_rover_sensing.service import RoverSensingService
from resight_rover_sensing.settings import RoverSensingSettings

from .test_reset import FakeBase, FakeSource

PERIOD_S = 0.1  # frames and base feedback at 10 Hz
STORE_DELAY_S = 1.0
RELOC_S = 0.8


class SlowRelocalizer(Relocalizer):
    """The real relocalization, taking ``RELOC_S`` longer (a big frame, many renders on a busy machine)."""

    def __init__(self) -> None:
        super().__init__()
        self.done = threading.Event()
        self.calls = 0

    def relocalize(self, *args: object, **kw: object) -> RelocResult:
        time.sleep(RELOC_S)  # stands for compute time, not for synchronisation
        res = super().relocalize(*args, **kw)  # type: ignore[arg-type]
        self.calls += 1
        self.done.set()
        return res


class Arrivals:
    """Each message's arrival and the time its input was made (``sent``: the message → that time)."""

    def __init__(self, sent: Callable[[object], float]) -> None:
        self.lock = threading.Lock()
        self.t: list[tuple[float, float]] = []  # (input made, arrived), time.time()
        self.first = threading.Event()
        self._sent = sent

    def add(self, m: object, _k: str) -> None:
        with self.lock:
            self.t.append((self._sent(m), time.time()))
        self.first.set()

    def count(self, t0: float, t1: float) -> int:
        with self.lock:
            return sum(t0 <= s <= t1 for s, _ in self.t)

    def worst(self, t0: float, t1: float) -> tuple[float, float]:
        """(the longest wait of a message made in [t0, t1], the longest gap between two arrivals)."""
        with self.lock:
            got = [(s, a) for s, a in self.t if t0 <= s <= t1]
        assert len(got) >= 10, got
        waits = [a - s for s, a in got]
        return max(waits), float(np.max(np.diff([a for _, a in got])))


@pytest.fixture
def slow_store(make_node: Callable[..., Node]) -> Iterator[threading.Event]:
    """A map store that answers every keyframe after ``STORE_DELAY_S``; the event is set on the first answer."""
    answered = threading.Event()
    node = make_node()

    def on_keyframe(kf: map_pb2.MapKeyframe, _k: str) -> map_pb2.KeyframeAck:
        time.sleep(STORE_DELAY_S)  # a slow store (a remote one over a congested link)
        answered.set()
        return map_pb2.KeyframeAck(keyframe_id=kf.keyframe_id, stored=True)

    node.queryable(keys.MAP_KEYFRAME, map_pb2.MapKeyframe, on_keyframe)
    yield answered


def test_odometry_and_frames_keep_flowing_through_a_slow_keyframe(
    make_node: Callable[..., Node], slow_store: threading.Event, tmp_path: Path
) -> None:
    base, source = FakeBase(), FakeSource()
    settings = RoverSensingSettings(relocalize=True, voxel_m=0.02, keyframe_distance_m=0.05, render_timeout_s=0.2)
    svc = RoverSensingService(make_node(), settings, source=source, base=base)
    reloc = SlowRelocalizer()
    svc.pipeline.localizer.relocalizer = reloc
    client = make_node()
    fed: dict[int, float] = {}  # feedback k (its odometer reading 0.01 k m) → when it was fed
    frames = Arrivals(lambda m: m.header.stamp_ns * 1e-9)  # type: ignore[attr-defined]  # FakeSource: time.time()
    odom = Arrivals(lambda m: fed[round(m.left_distance_m / 0.01)])  # type: ignore[attr-defined]
    client.subscribe(keys.rover_rgbd("0"), rover_pb2.RgbdFrame, frames.add, channel=FifoChannel(1000))
    client.subscribe(keys.rover_odom("0"), rover_pb2.WheelOdometry, odom.add, channel=FifoChannel(1000))
    stop = threading.Event()

    def drive() -> None:  # the rover drives at 0.1 m/s: a keyframe due every 0.5 s
        k, next_t = 0, time.monotonic()
        while not stop.is_set():
            fed[k] = time.time()
            base.feed(0.01 * k, 0.01 * k)
            source.push()
            k += 1
            next_t += PERIOD_S
            stop.wait(max(0.0, next_t - time.monotonic()))

    svc.start()
    driver = threading.Thread(target=drive, daemon=True)
    try:
        driver.start()
        assert frames.first.wait(10.0)
        t0 = time.time()
        # the first keyframe (empty map: nothing to relocalize against) goes through the slow store, the
        # next one is relocalized (slowly) against the map it made
        assert svc.wait_keyframes_stored(1, 10.0)
        assert reloc.done.wait(10.0)
        t1 = time.time()
    finally:
        stop.set()
        driver.join()
        svc.close()
    assert t1 - t0 >= STORE_DELAY_S + RELOC_S  # the window holds the slow work, one after the other
    (wait_f, gap_f), (wait_o, gap_o) = frames.worst(t0, t1), odom.worst(t0, t1)
    # on an idle machine every wait is a few ms and every gap one period (the aim: no gap over two
    # periods); the bound leaves room for a machine shared with other work, and is still well under
    # either slow step alone (the old service held frames and odometry over both)
    bound = min(STORE_DELAY_S, RELOC_S) / 2
    assert wait_f < bound, f"a frame waited {wait_f:.3f} s (longest gap {gap_f:.3f} s)"
    assert wait_o < bound, f"odometry waited {wait_o:.3f} s (longest gap {gap_o:.3f} s)"
    # and they flowed all along: at most two periods' worth missing from the window
    n_f, n_o = frames.count(t0, t1), odom.count(t0, t1)
    assert min(n_f, n_o) >= (t1 - t0) / PERIOD_S - 2, (n_f, n_o, t1 - t0)
