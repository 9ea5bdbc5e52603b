"""The dashboard in real headless Chromium against the real stack: `resight up --profile sim` (the
simulator behind the Tello and UGV protocols, every service its own process), inside a private
network namespace. The page shows the rover's and the drone's live images updating, refuses a
mission start without the token, starts the mission with it, follows the mission's states, and a
screenshot is saved to ``out/dashboard_live.png``."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

CHROMIUM = "/usr/bin/chromium"
OUT = Path(__file__).resolve().parents[2] / "out"

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        shutil.which(CHROMIUM) is None or shutil.which("unshare") is None, reason="needs Debian's chromium and unshare"
    ),
]

INNER = r"""
import json, os, re, signal, subprocess, sys, tempfile, time
from pathlib import Path
from playwright.sync_api import sync_playwright

work, shot, token = Path(sys.argv[1]), sys.argv[2], "live-e2e-token"
env = dict(os.environ, RESIGHT_RUN_DIR=str(work / "run"), RESIGHT_DATA_DIR=str(work / "data"),
           RESIGHT_DASHBOARD_TOKEN=token, RESIGHT_MISSION_PROFILE="none")
log = open(work / "up.log", "w")
up = subprocess.Popen([str(Path(sys.executable).parent / "resight"), "up", "--profile", "sim"], env=env,
                      stdout=log, stderr=subprocess.STDOUT)
result = {"ok": False}
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic"]
def wait_log(pattern, timeout):
    t = time.time() + timeout
    while time.time() < t:
        m = re.search(pattern, (work / "up.log").read_text())
        if m:
            return m
        time.sleep(0.5)
    raise TimeoutError(pattern)
def seq(page, stream):
    return page.eval_on_selector(f"figure[data-panel='{stream}'] img", "el => el.dataset.seq || ''")
try:
    url = wait_log(r"dashboard: (http://127\.0\.0\.1:\d+/)", 120).group(1)
    profile = tempfile.mkdtemp(prefix="resight-chromium-")
    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(profile, executable_path="/usr/bin/chromium", headless=True,
                                                   args=ARGS, viewport={"width": 1500, "height": 1250})
        page = ctx.new_page()
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        for _ in range(60):
            try:
                page.goto(url)
                break
            except Exception:
                time.sleep(1)
        page.wait_for_function("document.querySelector('#conn').textContent === 'live'", timeout=30000)
        updates = {}
        for stream in ("rover/0/color", "rover/0/depth", "drone/0/video"):
            page.wait_for_function(
                f"(() => {{ const i = document.querySelector(\"figure[data-panel='{stream}'] img\");"
                " return i && Number(i.dataset.frames || 0) >= 1; })()", timeout=120000)
            first = seq(page, stream)
            page.wait_for_function(f"document.querySelector(\"figure[data-panel='{stream}'] img\")"
                                   f".dataset.seq !== '{first}'", timeout=60000)
            updates[stream] = [first, seq(page, stream)]
        result["updates"] = updates
        # the map store has the rover's keyframes before a mission can start
        page.wait_for_function("document.querySelector('#map-info').textContent.includes('cells')", timeout=90000)
        page.fill("#token", "")
        page.click("#btn-start")
        page.wait_for_function("document.querySelector('#control-result').dataset.status === '401'", timeout=15000)
        result["without_token"] = page.inner_text("#control-result")
        page.fill("#token", token)
        page.fill("#operator", "live-e2e")
        states = []
        for attempt in range(10):  # the mission refuses (409) until the map and the drone are ready
            page.click("#btn-start")
            page.wait_for_function("['200','409','503','504'].includes(document.querySelector('#control-result')"
                                   ".dataset.status)", timeout=30000)
            status = page.eval_on_selector("#control-result", "el => el.dataset.status")
            if status == "200":
                break
            time.sleep(3)
        result["with_token"] = status
        t_end = time.time() + 200
        shot_taken = False
        while time.time() < t_end:
            st = page.inner_text("#mission-state").strip()
            if not states or states[-1] != st:
                states.append(st)
            if not shot_taken and st in ("APPROACH", "OVER_DECK", "DESCEND"):
                time.sleep(2)
                page.screenshot(path=shot, full_page=True)
                shot_taken = True
            if st in ("LANDED", "FAILED", "ABORTED"):
                break
            time.sleep(0.5)
        if not shot_taken:
            page.screenshot(path=shot, full_page=True)
        result["states"] = states
        result["timeline"] = page.inner_text("#timeline")
        result["errors"] = errors
        result["ok"] = True
        ctx.close()
finally:
    up.send_signal(signal.SIGINT)
    try:
        up.wait(15)
    except subprocess.TimeoutExpired:
        up.kill()
    (work / "result.json").write_text(json.dumps(result))
"""


def test_dashboard_against_the_live_stack(tmp_path: Path) -> None:
    OUT.mkdir(exist_ok=True)
    shot = OUT / "dashboard_live.png"
    script = tmp_path / "inner.py"
    script.write_text(INNER)
    cmd = f"ip link set lo up; exec {sys.executable} {script} {tmp_path} {shot}"
    p = subprocess.run(
        ["unshare", "-rn", "sh", "-c", cmd], env=dict(os.environ), capture_output=True, text=True, timeout=900
    )
    log = (tmp_path / "up.log").read_text() if (tmp_path / "up.log").exists() else ""
    res_file = tmp_path / "result.json"
    assert res_file.exists(), f"rc {p.returncode}\n{p.stderr[-3000:]}\n{log[-3000:]}"
    res = json.loads(res_file.read_text())
    assert res["ok"], f"{p.stderr[-3000:]}\n{log[-3000:]}"
    for stream, (first, later) in res["updates"].items():
        assert first != later, stream  # two different frames seen on every camera panel
    assert "401" in res["without_token"]
    assert res["with_token"] == "200"
    # the page followed the live mission through its states
    assert "TAKEOFF" in res["states"] or "LEAVE_ROVER" in res["states"], res["states"]
    assert res["states"][-1] in ("LANDED", "FAILED", "ABORTED"), res["states"]
    assert "PREFLIGHT" in res["timeline"]
    assert not res["errors"], res["errors"]
    assert shot.stat().st_size > 50_000
