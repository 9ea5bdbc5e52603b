"""Bounded hand-over: one slot per topic per client, coalescing across threads."""

from __future__ import annotations

import asyncio
import threading

from resight_dashboard.hub import Hub, Item


def test_client_slots_keep_only_the_newest_per_topic() -> None:
    async def run() -> None:
        hub = Hub(asyncio.get_running_loop(), max_topics=8)
        c = hub.connect("test")
        for i in range(1000):
            hub.publish(Item(f"t{i % 3}", text=str(i)))
        assert c.pending == 3
        assert c.dropped == 997
        batch = await c.get_batch()
        assert sorted(i.text or "" for i in batch) == ["997", "998", "999"]
        assert c.pending == 0
        # A late joiner gets the newest of every topic at once.
        late = hub.connect("late")
        assert {i.topic: i.text for i in await late.get_batch()} == {"t0": "999", "t1": "997", "t2": "998"}
        # Topic cap: more topics than the cap are refused, not stored.
        for i in range(20):
            hub.publish(Item(f"x{i}", text="."))
        assert len(hub.latest) == 8
        hub.disconnect(c)
        hub.disconnect(late)
        assert hub.n_clients == 0

    asyncio.run(run())


def test_post_from_threads_coalesces_and_delivers_the_last_value() -> None:
    async def run() -> None:
        loop = asyncio.get_running_loop()
        hub = Hub(loop)
        c = hub.connect("test")
        n_threads, n_each = 4, 2000

        def producer(k: int) -> None:
            for i in range(n_each):
                hub.post(Item(f"p{k}", text=str(i)))

        threads = [threading.Thread(target=producer, args=(k,)) for k in range(n_threads)]
        for t in threads:
            t.start()
        while any(t.is_alive() for t in threads):
            await asyncio.sleep(0.001)
        for _ in range(100):
            await asyncio.sleep(0)
        assert {k: hub.latest[f"p{k}"].text for k in range(n_threads)} == {k: str(n_each - 1) for k in range(n_threads)}
        # Far fewer loop callbacks than posts, and at most one pending item per topic per client.
        assert hub.coalesced > 0
        assert c.pending <= n_threads

    asyncio.run(run())
