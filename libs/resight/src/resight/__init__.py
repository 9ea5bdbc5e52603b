"""resight shared library: settings, bus (session, keys, codec, channels), runtime, geometry, render."""

import os

# numba probes TBB first and warns on Debian's older libtbb; OpenMP (libgomp) is what we run on.
os.environ.setdefault("NUMBA_THREADING_LAYER", "omp")
# libgomp's default has a thread that waits at a barrier spin (GOMP_SPINCOUNT 300 000 PAUSEs, ~15 ms
# where PAUSE takes ~140 cycles); on a shared 2-core machine the spinning thread takes the core the
# thread it waits for needs: a 2-thread render of the bench room took 64 ms instead of 12 while
# two other jobs ran. Passive threads sleep instead (a wake-up costs tens of microseconds).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"
