"""resight shared library: settings, bus (session, keys, codec, channels), runtime, geometry, render."""

import os

# numba probes TBB first and warns on Debian's older libtbb; OpenMP (libgomp) is what we run on.
os.environ.setdefault("NUMBA_THREADING_LAYER", "omp")

__version__ = "0.1.0"
