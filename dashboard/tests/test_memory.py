"""A browser that connects and never reads must not grow the server: the dashboard runs as its own
process, a raw-socket WebSocket client completes the handshake and then never reads, and the test
publishes 640 x 480 RGB-D frames at 30 Hz for a while. The server's RSS stays flat, that client's
queue stays at one slot per topic, and a second, reading client still gets fresh frames."""

from __future__ import annotations

import base64
import json
import os
import socket
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import psutil
import pytest
from resight import geometry
from resight.bus import keys
from resight.bus.node import Node
from resight.testing.bus import Router, unique_prefix
from resight.v1 import common_pb2, rover_pb2
from resight_dashboard.bridge import parse_frame
from resight_dashboard.testing import TOKEN, run_dashboard
from websockets.sync.client import connect

FRAME_HZ = 30.0
WARMUP_S = 4.0
MEASURE_S = 12.0
MAX_GROWTH_MB = 30.0


def _frames(n: int) -> list[rover_pb2.RgbdFrame]:
    rng = np.random.default_rng(1234)
    out = []
    for i in range(n):
        # Noise compresses badly: every JPEG is large, so keeping them would show in RSS at once.
        rgb = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
        depth = rng.integers(300, 6000, (480, 640), dtype=np.uint16)
        out.append(
            rover_pb2.RgbdFrame(
                header=common_pb2.Header(frame_id="rover/0/camera"),
                rover_id="0",
                seq=i,
                intrinsics=geometry.intrinsics(640, 480, 525.0, 525.0, 319.5, 239.5),
                color=geometry.image_msg(rgb, "rgb8"),
                depth=geometry.image_msg(depth, "16UC1"),
                depth_scale=1000.0,
            )
        )
    return out


def _stuck_client(url: str) -> socket.socket:
    """Open /ws, finish the handshake, and never read again (tiny receive buffer)."""
    host, port = url.removeprefix("http://").rstrip("/").split(":")
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect((host, int(port)))
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(
        (
            f"GET /ws HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    head = b""
    while b"\r\n\r\n" not in head:
        chunk = s.recv(1)
        assert chunk, "server closed during the handshake"
        head += chunk
    assert head.startswith(b"HTTP/1.1 101"), head
    return s


@pytest.mark.slow
def test_memory_stays_flat_with_a_client_that_never_reads(router: Router, tmp_path: Path) -> None:
    prefix = unique_prefix("memory")
    env = {
        "RESIGHT_BUS_CONNECT": router.endpoint,
        "RESIGHT_BUS_KEY_PREFIX": prefix,
        "RESIGHT_DASHBOARD_TOKEN": TOKEN,
        "RESIGHT_DASHBOARD_IMAGE_MAX_HZ": "30",
        "RESIGHT_DASHBOARD_WS_PING_S": "120",
        "RESIGHT_DASHBOARD_RECORDER": "false",
    }
    frames = _frames(6)
    from resight.testing.bus import client_settings

    pub_node = Node(client_settings(router.endpoint, prefix))
    stop = threading.Event()
    sent = [0]

    def publish() -> None:
        pub = pub_node.publisher(keys.rover_preview("0"), rover_pb2.RgbdFrame)
        t_next = time.monotonic()
        while not stop.is_set():
            f = frames[sent[0] % len(frames)]
            f.seq = sent[0]
            f.header.stamp_ns = time.time_ns()
            pub.put(f)
            sent[0] += 1
            t_next += 1.0 / FRAME_HZ
            time.sleep(max(0.0, t_next - time.monotonic()))

    with run_dashboard(env, tmp_path) as dash:
        proc = psutil.Process(dash.proc.pid)
        stuck = _stuck_client(dash.url)
        t = threading.Thread(target=publish, daemon=True)
        t.start()
        try:
            time.sleep(WARMUP_S)
            base_mb = proc.memory_info().rss / 1e6
            samples = []
            t_end = time.monotonic() + MEASURE_S
            while time.monotonic() < t_end:
                time.sleep(0.5)
                samples.append(proc.memory_info().rss / 1e6)
            clients = httpx.get(dash.url + "api/clients", timeout=5).json()
            # A second client that reads still gets fresh frames.
            seqs: set[int] = set()
            with connect(dash.url.replace("http://", "ws://") + "ws", open_timeout=5) as ws:
                deadline = time.monotonic() + 10
                while len(seqs) < 2 and time.monotonic() < deadline:
                    m = ws.recv(timeout=5)
                    if isinstance(m, bytes):
                        head, _ = parse_frame(m)
                        if head["stream"] == "rover/0/color":
                            seqs.add(head["seq"])
        finally:
            stop.set()
            t.join()
            stuck.close()
            pub_node.close()
    growth = max(samples) - base_mb
    # SIGTERM (sent when the block ends) shuts the server and the bus down cleanly.
    assert dash.proc.returncode == 0, dash.log()[-3000:]
    assert "dashboard stopped" in dash.log()
    print(
        json.dumps(
            {
                "published": sent[0],
                "rss_base_mb": round(base_mb, 1),
                "rss_max_mb": round(max(samples), 1),
                "growth_mb": round(growth, 1),
                "clients": clients,
            }
        )
    )
    assert sent[0] > FRAME_HZ * (WARMUP_S + MEASURE_S) * 0.5
    assert growth < MAX_GROWTH_MB, f"server RSS grew {growth:.1f} MB (from {base_mb:.1f} MB): {samples}"
    stuck_stats = min(clients, key=lambda c: c["client_id"])
    assert stuck_stats["pending"] <= 8, stuck_stats  # one slot per topic, never a backlog
    assert stuck_stats["pending_bytes"] < 3_000_000, stuck_stats
    assert stuck_stats["dropped"] > 50, stuck_stats  # it really was offered frames it could not take
    assert len(seqs) >= 2, f"the reading client got {seqs}"
