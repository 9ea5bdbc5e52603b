"""Test support that is real code, not mocks: free ports, an in-process Zenoh router, unique key
prefixes, a tiny echo service, and the canonical message generator behind the golden files.

Pytest fixtures live in :mod:`resight.testing.fixtures`; import them into a ``conftest.py``::

    from resight.testing.fixtures import bus, free_port, key_prefix, make_node, router  # noqa: F401
"""
