"""resight shared library: settings, bus (session, keys, codec, channels), runtime, geometry, render."""

__version__ = "0.1.0"
