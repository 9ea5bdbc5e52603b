"""End to end in real headless Chromium: a router, the dashboard process, and publishers of real
frames and real queryables (rover RGB-D, drone video/state, fused pose, mission status, a map and a
renderer stand-in). The page shows images updating, a control is refused without the token (401 on
the page) and goes through with it; a screenshot is saved to ``out/dashboard.png``."""

from __future__ import annotations

import math
import shutil
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from resight import geometry
from resight.bus import keys
from resight.bus.node import Node
from resight.runtime import Heartbeat
from resight.testing.bus import Router, client_settings, unique_prefix
from resight.v1 import (
    common_pb2,
    drone_pb2,
    map_pb2,
    mission_pb2,
    render_pb2,
    rover_pb2,
    sim_pb2,
    tracker_pb2,
)
from resight_dashboard.testing import TOKEN, drone_state, rgbd_frame, run_dashboard, tracked_pose, video_frame

CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
]
OUT = Path(__file__).resolve().parents[2] / "out"

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(shutil.which(CHROMIUM) is None, reason="needs Debian's chromium"),
]


def _room_points(n: int = 20000) -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any]]:
    """A 6 x 4 m room: floor, four walls and a table, coloured by surface (seeded)."""
    rng = np.random.default_rng(42)
    parts, cols = [], []
    floor = np.c_[rng.uniform(-1, 5, n // 2), rng.uniform(-2, 2, n // 2), np.zeros(n // 2)]
    parts.append(floor)
    cols.append(np.tile([90, 80, 70], (len(floor), 1)))
    for x0, y0, x1, y1, c in (
        (-1, -2, 5, -2, (180, 60, 60)),
        (-1, 2, 5, 2, (60, 160, 60)),
        (-1, -2, -1, 2, (60, 90, 190)),
        (5, -2, 5, 2, (200, 190, 60)),
    ):
        m = n // 10
        t = rng.uniform(0, 1, m)
        parts.append(np.c_[x0 + (x1 - x0) * t, y0 + (y1 - y0) * t, rng.uniform(0, 2.5, m)])
        cols.append(np.tile(c, (m, 1)))
    table = np.c_[rng.uniform(2, 3, n // 20), rng.uniform(0.5, 1.2, n // 20), np.full(n // 20, 0.75)]
    parts.append(table)
    cols.append(np.tile([150, 100, 40], (len(table), 1)))
    return np.vstack(parts).astype("<f4"), np.vstack(cols).astype(np.uint8)


class FakeStack:
    """Publishes real messages and answers real queries on a key prefix (what the services would)."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.commands: list[drone_pb2.DroneCommand] = []
        self.renders = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.pts, self.cols = _room_points()

    def start(self) -> None:
        n = self.node
        n.queryable(keys.drone_cmd("0"), drone_pb2.DroneCommand, self._on_cmd)
        n.queryable(keys.MAP_QUERY, map_pb2.MapQuery, self._on_map)
        n.queryable(keys.RENDER_VIEW, render_pb2.RenderRequest, self._on_render)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join()

    def _on_cmd(self, cmd: drone_pb2.DroneCommand, _key: str) -> drone_pb2.DroneCommandAck:
        self.commands.append(cmd)
        return drone_pb2.DroneCommandAck(
            drone_id=cmd.drone_id,
            request_id=cmd.request_id,
            kind=cmd.kind,
            outcome=drone_pb2.DroneCommandAck.OUTCOME_OK,
            sent="land",
        )

    def _on_map(self, q: map_pb2.MapQuery, _key: str) -> map_pb2.MapAnswer:
        return map_pb2.MapAnswer(
            points_xyz_f32=self.pts.tobytes(),
            colors_rgb8=self.cols.tobytes(),
            count=len(self.pts),
            stats=map_pb2.MapStats(points=len(self.pts), map_version=3),
        )

    def _on_render(self, req: render_pb2.RenderRequest, _key: str) -> render_pb2.RenderResponse:
        intr = req.intrinsics
        T = geometry.pose_to_T(req.T_world_camera[0])
        # A stand-in view: sky/floor split at the horizon the camera's pitch implies, tinted by yaw.
        h, w = intr.height, intr.width
        img = np.zeros((h, w, 3), np.uint8)
        yaw = math.atan2(T[1, 2], T[0, 2])
        img[: h // 2] = (120, 150, int(128 + 120 * math.sin(yaw)))
        img[h // 2 :] = (90, 80, 70)
        self.renders += 1
        return render_pb2.RenderResponse(
            views=[render_pb2.RenderView(color=geometry.image_msg(img, "rgb8"), valid_ratio=1.0)],
            render_ms=3.0,
            map_version=3,
        )

    def _run(self) -> None:
        n = self.node
        pubs = {
            "rgbd": n.publisher(keys.rover_preview("0"), rover_pb2.RgbdFrame),
            "video": n.publisher(keys.drone_video("0"), drone_pb2.DroneVideoFrame),
            "state": n.publisher(keys.drone_state("0"), drone_pb2.DroneState),
            "pose": n.publisher(keys.drone_pose("0"), tracker_pb2.TrackedPose),
            "rpose": n.publisher(keys.rover_pose("0"), rover_pb2.RoverPose),
            "truth": n.publisher(keys.sim_truth("drone", "0"), sim_pb2.TruthPose),
            "mission": n.publisher(keys.MISSION_STATUS, mission_pb2.MissionStatus),
            "stats": n.publisher(keys.MAP_STATS, map_pb2.MapStats),
        }
        t0 = time.monotonic()
        history = [
            mission_pb2.MissionTransition(
                stamp_ns=time.time_ns(),
                from_state="IDLE",
                to_state="PREFLIGHT",
                reason="operator start",
                drone_id="0",
            ),
            mission_pb2.MissionTransition(
                stamp_ns=time.time_ns(),
                from_state="PREFLIGHT",
                to_state="EXPLORE",
                reason="scene matched: 212 SIFT inliers",
                drone_id="0",
            ),
        ]
        i = 0
        while not self._stop.wait(0.1):
            i += 1
            s = time.monotonic() - t0
            x, y = 1.0 + 0.8 * math.cos(0.4 * s), 0.8 * math.sin(0.4 * s)
            pubs["rgbd"].put(rgbd_frame(i))
            pubs["video"].put(video_frame(i))
            pubs["state"].put(drone_state(battery=87.0))
            pubs["pose"].put(tracked_pose(x=x, y=y))
            T_rover = geometry.body_pose(0.1 * s, 0.0, 0.0, 0.05 * s)
            pubs["rpose"].put(
                rover_pb2.RoverPose(
                    rover_id="0",
                    T_world_base=geometry.T_to_pose(T_rover),
                    source=rover_pb2.RoverPose.SOURCE_ODOMETRY,
                )
            )
            pubs["truth"].put(
                sim_pb2.TruthPose(
                    vehicle_id="0",
                    flying=True,
                    T_world_body=geometry.T_to_pose(geometry.body_pose(x + 0.05, y - 0.03, 1.2, 0.3)),
                )
            )
            if i % 10 == 0:
                pubs["mission"].put(
                    mission_pb2.MissionStatus(
                        header=common_pb2.Header(stamp_ns=time.time_ns()),
                        mission_id="m-e2e",
                        state="EXPLORE",
                        reason="flying the exploration pattern",
                        active=True,
                        history=history,
                        drone_id="0",
                        landing_error_m=float("nan"),
                    )
                )
                pubs["stats"].put(map_pb2.MapStats(points=len(self.pts), map_version=3, keyframes=12))


@pytest.fixture
def stack(router: Router, tmp_path: Path) -> Iterator[tuple[str, FakeStack]]:
    prefix = unique_prefix("e2e")
    node = Node(client_settings(router.endpoint, prefix))
    fake = FakeStack(node)
    fake.start()
    hb = Heartbeat(node, "e2e_stack", "0")
    hb.start()
    env = {
        "RESIGHT_BUS_CONNECT": router.endpoint,
        "RESIGHT_BUS_KEY_PREFIX": prefix,
        "RESIGHT_DASHBOARD_TOKEN": TOKEN,
        "RESIGHT_DASHBOARD_RECORDER": "false",
        "RESIGHT_DASHBOARD_MAP_PERIOD_S": "1",
    }
    try:
        with run_dashboard(env, tmp_path) as dash:
            yield dash.url, fake
    finally:
        hb.close()
        fake.close()
        node.close()


def _seq(page: Any, stream: str) -> str:
    return str(page.eval_on_selector(f"figure[data-panel='{stream}'] img", "el => el.dataset.seq || ''"))


def test_dashboard_in_chromium(stack: tuple[str, FakeStack]) -> None:
    from playwright.sync_api import sync_playwright

    url, fake = stack
    OUT.mkdir(exist_ok=True)
    shot = OUT / "dashboard.png"
    profile = tempfile.mkdtemp(prefix="resight-chromium-")
    try:
        with sync_playwright() as p:
            ctx = p.chromium.launch_persistent_context(
                profile,
                executable_path=CHROMIUM,
                headless=True,
                args=ARGS,
                viewport={"width": 1500, "height": 1250},
            )
            page = ctx.new_page()
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(url)
            page.wait_for_function("document.querySelector('#conn').textContent === 'live'", timeout=15000)

            # Images update: two different frames on each camera panel.
            for stream in ("rover/0/color", "rover/0/depth", "drone/0/video"):
                page.wait_for_function(
                    f"(() => {{ const i = document.querySelector(\"figure[data-panel='{stream}'] img\");"
                    " return i && Number(i.dataset.frames || 0) >= 1; })()",
                    timeout=15000,
                )
                first = _seq(page, stream)
                page.wait_for_function(
                    f"document.querySelector(\"figure[data-panel='{stream}'] img\").dataset.seq !== '{first}'",
                    timeout=15000,
                )
                assert _seq(page, stream) != first
            page.wait_for_function(
                "Number(document.querySelector(\"figure[data-panel='drone/0/render'] img\").dataset.frames || 0) >= 1",
                timeout=15000,
            )
            page.wait_for_function("document.querySelector('#map-info').textContent.includes('cells')", timeout=15000)
            page.wait_for_function("document.querySelector('#mission-state').textContent === 'EXPLORE'", timeout=15000)
            assert page.inner_text("#drone-0-battery") == "87 %"
            assert "scene matched" in page.inner_text("#timeline")
            page.wait_for_function(
                "document.querySelector('#services tbody').textContent.includes('e2e_stack')", timeout=15000
            )
            # The image is really a picture: the rover colour frame decodes to its size.
            w = page.eval_on_selector("figure[data-panel='rover/0/color'] img", "el => el.naturalWidth")
            assert w == 320

            # A control without the token is refused, and the page says so; nothing reached the drone.
            page.fill("#token", "")
            page.click("#btn-land")
            page.wait_for_function("document.querySelector('#control-result').dataset.status === '401'", timeout=10000)
            assert "401" in page.inner_text("#control-result")
            assert fake.commands == []

            # With the token it goes through to the drone's command queryable.
            page.fill("#token", TOKEN)
            page.fill("#operator", "e2e-operator")
            page.click("#btn-land")
            page.wait_for_function("document.querySelector('#control-result').dataset.status === '200'", timeout=10000)
            assert "200" in page.inner_text("#control-result")
            assert [c.kind for c in fake.commands] == [drone_pb2.DroneCommand.KIND_LAND]
            assert fake.commands[0].operator == "e2e-operator"
            assert fake.renders >= 1
            time.sleep(1.0)  # let the map and the trajectories draw a few more times
            page.screenshot(path=str(shot), full_page=True)
            assert not errors, errors
            ctx.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)
    assert shot.stat().st_size > 20_000
    print(f"screenshot: {shot}")
