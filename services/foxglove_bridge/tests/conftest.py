from resight.testing.fixtures import bus, free_port, key_prefix, make_node, router  # noqa: F401
