"""Real-time driver of a lock-step :class:`Simulation`: one thread steps it by wall-clock time
times a time scale, runs periodic tasks on simulated time, and guards it with one lock that the
protocol endpoints (Tello UDP, UGV serial) take to read or command it.

The world can be replaced while everything runs (:meth:`RealtimeRunner.swap`, a reset over the
bus): the endpoints read ``runner.sim`` under the lock on every call, never keep it, and a thread
waiting for simulated time passes :attr:`RealtimeRunner.generation` to hear of the swap.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from resight_sim.lockstep import Simulation

log = logging.getLogger(__name__)


@dataclass
class _Task:
    name: str
    period_s: float
    fn: Callable[[Simulation], None]
    next_s: float = 0.0
    errors: int = 0


class RealtimeRunner:
    """Steps ``sim`` in real time (``time_scale`` simulated seconds per wall second)."""

    def __init__(
        self, sim: Simulation, time_scale: float = 1.0, step_s: float = 1 / 60, max_step_s: float = 1 / 60
    ) -> None:
        if not time_scale > 0:
            raise ValueError(f"time scale must be > 0, got {time_scale}")
        self.sim = sim
        self.time_scale = time_scale
        self.step_s = step_s
        self.max_step_s = max_step_s
        self.lock = threading.RLock()
        self._tasks: list[_Task] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.steps = 0
        self.generation = 0  # counts swaps of the world

    def swap(self, sim: Simulation) -> Simulation:
        """Replace the world (under the lock) and return the old one; periodic tasks restart on the
        new world's clock."""
        with self.lock:
            old, self.sim = self.sim, sim
            for task in self._tasks:
                task.next_s = sim.t_s
            self.generation += 1
        return old

    def every(self, name: str, period_sim_s: float, fn: Callable[[Simulation], None]) -> None:
        """Run ``fn(sim)`` (under the lock) every ``period_sim_s`` of simulated time."""
        self._tasks.append(_Task(name, period_sim_s, fn, self.sim.t_s))

    def wait_sim_time(self, t_s: float, stop: threading.Event, generation: int | None = None) -> bool:
        """Block until simulated time reaches ``t_s`` (or, given ``generation``, until the world is
        swapped: its clock starts again); False when ``stop`` (or the runner) stopped."""
        while self.sim.t_s + 1e-9 < t_s and (generation is None or generation == self.generation):
            if stop.wait(0.003) or self._stop.is_set():
                return False
        return not stop.is_set()

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="sim-step", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def _run_tasks(self) -> None:
        for task in self._tasks:
            if self.sim.t_s + 1e-9 >= task.next_s:
                task.next_s = max(task.next_s + task.period_s, self.sim.t_s)
                try:
                    task.fn(self.sim)
                except Exception as exc:  # a failing output must not stop the world
                    task.errors += 1
                    if task.errors == 1 or task.errors % 100 == 0:
                        log.error("sim task %s failed (%d times): %s", task.name, task.errors, exc)

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            owed = (now - last) * self.time_scale
            last = now
            # catch up in bounded steps (the lock is released between them so protocol threads
            # are never starved); drop time beyond 0.5 s (a stall is not physics)
            owed = min(owed, 0.5)
            while owed > 1e-9 and not self._stop.is_set():
                dt = min(owed, self.max_step_s)
                with self.lock:
                    self.sim.step(dt)
                    self.steps += 1
                    self._run_tasks()
                owed -= dt
            spent = time.monotonic() - now
            self._stop.wait(max(0.0, self.step_s / self.time_scale - spent))
