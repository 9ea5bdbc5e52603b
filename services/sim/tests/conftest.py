from __future__ import annotations

import pytest
from resight.testing.fixtures import bus, free_port, key_prefix, make_node, router  # noqa: F401
from resight_sim.world import World


@pytest.fixture(scope="session")
def world() -> World:
    """The default room, built once (textures take a couple of seconds)."""
    return World.load(None, seed=0)
