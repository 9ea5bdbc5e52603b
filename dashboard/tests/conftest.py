"""Fixtures for the dashboard's tests (real router, real client sessions; see resight.testing.fixtures)."""

from resight.testing.fixtures import bus, free_port, key_prefix, make_node, router

__all__ = ["bus", "free_port", "key_prefix", "make_node", "router"]
