"""Fixtures for every test under tests/ (see resight.testing.fixtures for what each one gives)."""

from resight.testing.fixtures import bus, free_port, key_prefix, make_node, router

__all__ = ["bus", "free_port", "key_prefix", "make_node", "router"]
