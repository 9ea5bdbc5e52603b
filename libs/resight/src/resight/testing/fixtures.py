"""Pytest fixtures shared by every test folder. Import them into a conftest::

    from resight.testing.fixtures import bus, free_port, key_prefix, make_node, router  # noqa: F401

- ``free_port``: an int port on 127.0.0.1.
- ``router``: a :class:`resight.testing.bus.Router` (router-mode session in the test process,
  ``router.endpoint`` = ``tcp/127.0.0.1:<free port>``), one per test module.
- ``key_prefix``: a unique key prefix per test.
- ``bus``: client ``BusSettings`` connected to ``router`` with ``key_prefix`` applied.
- ``make_node``: ``make_node(**overrides) -> Node`` on ``bus``; every node is closed after the test.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest

from resight.bus.node import Node
from resight.settings import BusSettings
from resight.testing import bus as tbus


@pytest.fixture
def free_port() -> int:
    return tbus.free_port()


@pytest.fixture(scope="module")
def router() -> Iterator[tbus.Router]:
    with tbus.open_router() as r:
        yield r


@pytest.fixture
def key_prefix(request: pytest.FixtureRequest) -> str:
    return tbus.unique_prefix(request.node.name)


@pytest.fixture
def bus(router: tbus.Router, key_prefix: str) -> BusSettings:
    return tbus.client_settings(router.endpoint, key_prefix)


@pytest.fixture
def make_node(bus: BusSettings) -> Iterator[Callable[..., Node]]:
    nodes: list[Node] = []

    def make(**overrides: object) -> Node:
        settings = bus.model_copy(update=overrides) if overrides else bus
        node = Node(settings)
        nodes.append(node)
        return node

    yield make
    for node in reversed(nodes):
        node.close()
