"""``python -m resight.launcher.standby MODULE``: MODULE's ``__main__`` as a launcher's standby process.

A standby imports and warms up while the stack runs (:func:`resight.runtime.stand_by`); on two cores that
must not take CPU from the services at work, so it does so under ``SCHED_IDLE`` (the CPU no one else wants)
when it may leave that policy again: with ``CAP_SYS_NICE`` (root on a host, not in a default container).
Taking over, :func:`leave_idle` puts every thread of the process back under ``SCHED_OTHER``.
"""

from __future__ import annotations

import os
import runpy
import sys

CAP_SYS_NICE = 23


def may_leave_idle() -> bool:
    """Whether this process holds CAP_SYS_NICE (leaving SCHED_IDLE needs it)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("CapEff:"):
                    return bool(int(line.split()[1], 16) >> CAP_SYS_NICE & 1)
    except (OSError, ValueError):
        pass
    return False


def enter_idle() -> bool:
    """This process under SCHED_IDLE when it can come back (True: it is)."""
    if not hasattr(os, "SCHED_IDLE") or not may_leave_idle():
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except OSError:
        return False
    return True


def leave_idle() -> None:
    """Every thread of this process back under SCHED_OTHER (nothing when it was not idle)."""
    if not hasattr(os, "SCHED_IDLE"):
        return
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    for tid in tids:
        try:
            if os.sched_getscheduler(tid) == os.SCHED_IDLE:
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass


def main() -> None:
    if len(sys.argv) < 2:
        raise SystemExit("usage: python -m resight.launcher.standby MODULE")
    module = sys.argv[1]
    enter_idle()
    sys.argv = [module, *sys.argv[2:]]
    runpy.run_module(module, run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main()
