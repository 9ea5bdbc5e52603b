"""The launcher: a router-mode Zenoh session plus every service of a profile as its own process."""
