"""glibc's allocator set for a process that handles frames of a few megabytes (images, their messages).

glibc serves a request above its mmap threshold with a fresh mapping, unmapped again on free, and gives
the free top of its heap back to the kernel once it exceeds the trim threshold. Both thresholds follow the
largest block freed so far (a 1.5 MB RGB-D frame: mmap above 1.5 MB, trim above 3 MB), so a service that
allocates a few such buffers a frame and frees them keeps returning their pages and faulting them in
again, zero-filled by the kernel (Zenoh's own buffers too: Rust allocates with glibc's malloc). On a
loaded 2-core machine, publishing 300 RGB-D frames of 1.5 MB at 30 Hz through a router took 2.5–2.7 CPU s
and 482 k minor faults, 0.8–0.9 s and 500 faults with the thresholds below; rover_sensing's receive →
republish path of one frame 9.3 → 1.1 ms (the README's "Frames of a few megabytes"). Fixed thresholds keep
such buffers in the heap and reuse them; what they cost is at most ``TRIM_THRESHOLD_B`` of free heap an
arena keeps instead of returning it.

A threshold set by glibc's own environment variable (``MALLOC_MMAP_THRESHOLD_``,
``MALLOC_TRIM_THRESHOLD_``) wins. Elsewhere than glibc this does nothing.
"""

from __future__ import annotations

import ctypes
import logging
import os
import sys

log = logging.getLogger(__name__)

M_TRIM_THRESHOLD = -1  # glibc's mallopt parameters (malloc.h)
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_B = 32 << 20  # glibc's largest allowed value (64-bit): blocks up to 32 MB come from the heap
TRIM_THRESHOLD_B = 64 << 20  # an arena keeps up to 64 MB of free heap


def keep_frames_in_heap() -> dict[str, int]:
    """Set glibc's mmap and trim thresholds for this process (its later allocations); returns what was
    set (parameter name → bytes), empty when nothing was (not glibc, or the environment sets both)."""
    if not sys.platform.startswith("linux"):
        return {}
    try:
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
        libc.gnu_get_libc_version  # noqa: B018 (present in glibc only: musl has a mallopt that does nothing)
    except (OSError, AttributeError):
        return {}
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    done = {}
    for name, param, value in (
        ("mmap_threshold", M_MMAP_THRESHOLD, MMAP_THRESHOLD_B),
        ("trim_threshold", M_TRIM_THRESHOLD, TRIM_THRESHOLD_B),
    ):
        if f"MALLOC_{name.upper()}_" in os.environ:
            continue
        if mallopt(param, value) == 1:
            done[name] = value
        else:
            log.warning("glibc refused mallopt(%s, %d)", name, value)
    return done
