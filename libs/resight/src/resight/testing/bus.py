"""Real Zenoh plumbing for tests: free loopback ports, an in-process router, client settings."""

from __future__ import annotations

import socket
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import zenoh

from resight.settings import BusSettings


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (bind port 0, read it, release it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def unique_prefix(label: str = "test") -> str:
    """A key prefix no other test uses, so tests can share one router."""
    safe = "".join(c if c.isalnum() or c in "_-" else "_" for c in label)[:40] or "test"
    return f"t_{safe}_{uuid.uuid4().hex[:10]}"


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def router_settings(port: int) -> BusSettings:
    return BusSettings(mode="router", listen=[endpoint(port)], connect=[])


def client_settings(router_endpoint: str, key_prefix: str = "", **extra: object) -> BusSettings:
    return BusSettings(mode="client", connect=[router_endpoint], key_prefix=key_prefix, **extra)  # type: ignore[arg-type]


@dataclass
class Router:
    """A router-mode session running inside the test process."""

    session: zenoh.Session
    port: int

    @property
    def endpoint(self) -> str:
        return endpoint(self.port)


@contextmanager
def open_router(port: int | None = None, attempts: int = 5) -> Iterator[Router]:
    """Open a router on a free loopback port (retrying if another process grabbed it first)."""
    last: Exception | None = None
    for _ in range(attempts):
        p = port if port is not None else free_port()
        try:
            session = zenoh.open(router_settings(p).zenoh_config())
        except zenoh.ZError as exc:
            last = exc
            if port is not None:
                raise
            time.sleep(0.05)
            continue
        try:
            yield Router(session, p)
        finally:
            session.close()  # type: ignore[no-untyped-call]
        return
    raise RuntimeError(f"could not open a Zenoh router on a free port: {last}")


def wait_until(predicate: object, timeout_s: float = 5.0, period_s: float = 0.02) -> bool:
    """Poll ``predicate()`` until it is truthy or ``timeout_s`` passes; returns the last result."""
    assert callable(predicate)
    deadline = time.monotonic() + timeout_s
    while True:
        if predicate():
            return True
        if time.monotonic() >= deadline:
            return bool(predicate())
        time.sleep(period_s)
