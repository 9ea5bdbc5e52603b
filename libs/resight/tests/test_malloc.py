"""resight.malloc: with glibc's thresholds fixed, frames of a few MB allocated and freed in turn reuse the
heap's pages instead of faulting fresh zero-filled ones in for every frame (each variant in its own
process: the setting is the process's)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

FRAME_B = 1_536_000  # one 640 x 480 RGB-D frame's colour and depth
FRAMES = 50
PAGE_B = os.sysconf("SC_PAGE_SIZE")

# three frame-sized buffers alive at once (a message, its decoded arrays, the republished message), then
# freed: more than glibc's dynamic trim threshold (twice the largest freed block) comes free each time
SCRIPT = f"""
import resource, sys
import numpy as np
from resight import malloc
set_ = malloc.keep_frames_in_heap() if sys.argv[1] == "tuned" else {{}}
def frame():
    bufs = [np.empty({FRAME_B}, np.uint8) for _ in range(3)]
    for b in bufs:
        b[:] = 1  # touched, as a decoded image is
frame()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range({FRAMES}):
    frame()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before, len(set_))
"""


def faults(variant: str) -> tuple[int, int]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT, variant], env=env, capture_output=True, text=True, check=True, timeout=60
    ).stdout.split()
    return int(out[0]), int(out[1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's allocator")
def test_frames_reuse_heap_pages_once_the_thresholds_are_set() -> None:
    pages_per_frame = 3 * FRAME_B // PAGE_B
    plain, n_plain = faults("plain")
    tuned, n_tuned = faults("tuned")
    assert n_plain == 0 and n_tuned == 2  # both thresholds set
    # glibc's own thresholds: the freed top is trimmed, each frame faults its pages in again
    assert plain > 0.8 * FRAMES * pages_per_frame, plain
    # fixed ones: the pages of the first frame serve every later one
    assert tuned < 0.05 * FRAMES * pages_per_frame, tuned


def test_the_environment_wins() -> None:
    env = {**os.environ, "MALLOC_TRIM_THRESHOLD_": str(1 << 20)}
    code = "from resight import malloc; print(sorted(malloc.keep_frames_in_heap()))"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True, timeout=60)
    expected = "['mmap_threshold']" if sys.platform.startswith("linux") else "[]"
    assert out.stdout.strip() == expected
