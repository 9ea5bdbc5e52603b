"""The launcher with the real echo service as its children: restart after kill -9, clean stop on
Ctrl-C, detach + down, the dashboard line, bad settings, and garbage on a key."""

from __future__ import annotations

import io
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import psutil
import pytest
from resight.bus import FifoChannel, codec, keys
from resight.bus.node import Node
from resight.cli import main as resight_main
from resight.launcher.cli_up import SetupError, launcher_id_setting, parse_added, select_services
from resight.launcher.profiles import ServiceSpec
from resight.launcher.status import collect
from resight.launcher.supervisor import Launcher, RestartPolicy, client_endpoint, default_launcher_id
from resight.testing.bus import (
    client_settings,
    endpoint,
    free_port,
    router_settings,
    unique_prefix,
    wait_until,
)
from resight.v1 import common_pb2, drone_pb2, map_pb2

ECHO = "resight.testing.echo_service"
RESIGHT = [str(Path(sys.executable).parent / "resight")]


def _alive_pids(node: Node) -> dict[str, int]:
    """service -> pid of every service that has a liveliness token AND a heartbeat."""
    st = collect(node, wait_s=1.2)  # heartbeats come at 1 Hz
    return {s.service: s.health.pid for s in st.services if s.alive and s.health is not None}


def _liveliness(node: Node) -> set[str]:
    return {s.service for s in collect(node, wait_s=0.0).services if s.alive}


@pytest.fixture
def stack(tmp_path: Path) -> Iterator[tuple[Launcher, Node, io.StringIO]]:
    port = free_port()
    prefix = unique_prefix("launcher")
    out = io.StringIO()
    specs = [
        ServiceSpec("echo_a", ECHO, env={"RESIGHT_BUS_KEY_PREFIX": prefix}),
        ServiceSpec("echo_b", ECHO, env={"RESIGHT_BUS_KEY_PREFIX": prefix}),
    ]
    bus = router_settings(port).model_copy(update={"key_prefix": prefix})
    launcher = Launcher(
        specs, bus, run_dir=tmp_path / "run", data_dir=tmp_path / "data", out=out, restart=RestartPolicy()
    )
    launcher.start()
    node = Node(client_settings(endpoint(port), prefix))
    try:
        assert wait_until(lambda: {"echo_a", "echo_b"} <= _liveliness(node), 15.0), out.getvalue()
        yield launcher, node, out
    finally:
        node.close()
        launcher.stop()


def test_kill_9_child_is_back(stack: tuple[Launcher, Node, io.StringIO]) -> None:
    """(How fast: ``resight eval chaos`` measures it; a loaded machine must not fail this test.)"""
    launcher, node, out = stack
    old = launcher.pids()["echo_a"]
    assert old is not None
    other = launcher.pids()["echo_b"]
    os.kill(old, signal.SIGKILL)
    # back = a new process with its liveliness token declared again
    assert wait_until(lambda: launcher.pids()["echo_a"] not in (None, old) and "echo_a" in _liveliness(node), 30.0)
    assert launcher.pids()["echo_b"] == other  # the sibling was left alone
    assert "echo_a exited" not in out.getvalue()  # launcher logs go to its log, not the child stream
    assert "[echo_a]" in out.getvalue() and "[echo_b]" in out.getvalue()


def test_prefixed_output_and_republish(stack: tuple[Launcher, Node, io.StringIO]) -> None:
    launcher, node, out = stack
    lines = out.getvalue().splitlines()
    started = [ln for ln in lines if "started (pid" in ln]
    assert any(ln.startswith("[echo_a] ") and "echo_a/0 started" in ln for ln in started), lines
    assert any(ln.startswith("[echo_b] ") and "echo_b/0 started" in ln for ln in started), lines


def test_garbage_on_a_key_one_warning_service_alive(stack: tuple[Launcher, Node, io.StringIO]) -> None:
    launcher, node, out = stack
    got: list[drone_pb2.DroneState] = []
    node.subscribe(
        keys.echo("echo_a", "out"), drone_pb2.DroneState, lambda m, k: got.append(m), channel=FifoChannel(100)
    )
    pub = node.publisher(keys.echo("echo_a", "in"), drone_pb2.DroneState, sensor=False)
    in_key = node.key(keys.echo("echo_a", "in"))

    def ping(i: int) -> None:
        pub.put(drone_pb2.DroneState(header=common_pb2.Header(stamp_ns=i), drone_id="0", height_m=0.5 * i))

    # wait until the echo path works end to end
    assert wait_until(lambda: (ping(1), bool(got))[1], 10.0)
    wrong, wrong_enc = codec.encode(map_pb2.MapStats(keyframes=9))
    for _ in range(5):
        node.session.put(
            in_key, b"\x0a\xff\xff\xff\xff not protobuf", encoding=codec.encoding_for(drone_pb2.DroneState)
        )
        time.sleep(0.01)
    for _ in range(3):
        node.session.put(in_key, wrong, encoding=wrong_enc)
        time.sleep(0.01)
    got.clear()
    ping(77)
    assert wait_until(lambda: any(m.header.stamp_ns == 77 for m in got), 5.0)
    echoed = next(m for m in got if m.header.stamp_ns == 77)
    assert echoed.height_m == pytest.approx(38.5)
    time.sleep(0.2)
    lines = [ln for ln in out.getvalue().splitlines() if ln.startswith("[echo_a]") and " WARNING " in ln]
    assert len([ln for ln in lines if "malformed" in ln]) == 1, lines
    assert len([ln for ln in lines if "schema mismatch" in ln]) == 1, lines
    assert all(in_key in ln for ln in lines), lines
    assert launcher.pids()["echo_a"] is not None


def test_kill_9_of_the_router_is_answered_and_the_same_services_find_the_new_one(
    stack: tuple[Launcher, Node, io.StringIO],
) -> None:
    launcher, node, out = stack
    before = launcher.pids()
    got: list[drone_pb2.DroneState] = []
    node.subscribe(
        keys.echo("echo_a", "out"), drone_pb2.DroneState, lambda m, k: got.append(m), channel=FifoChannel(100)
    )
    pub = node.publisher(keys.echo("echo_a", "in"), drone_pb2.DroneState, sensor=False)

    def echoed(i: int) -> bool:
        pub.put(drone_pb2.DroneState(header=common_pb2.Header(stamp_ns=i), drone_id="0", height_m=0.1 * i))
        return any(m.header.stamp_ns == i for m in got)

    assert wait_until(lambda: echoed(1), 10.0)
    os.kill(before["router"], signal.SIGKILL)  # type: ignore[arg-type]
    assert wait_until(lambda: launcher.pids()["router"] not in (None, before["router"]), 10.0), out.getvalue()
    # the services were not restarted: the processes that were there found the new router (and so did we)
    assert wait_until(lambda: echoed(2), 15.0), out.getvalue()
    assert launcher.pids()["echo_a"] == before["echo_a"] and launcher.pids()["echo_b"] == before["echo_b"]
    assert wait_until(lambda: {"echo_a", "echo_b", "router", "launcher"} <= _liveliness(node), 10.0)


def test_restart_policy_backoff() -> None:
    p = RestartPolicy()
    delays = []
    d: float | None = None
    for _ in range(8):
        d = p.next_delay(d, uptime_s=1.0)
        delays.append(d)
    assert delays == [0.1, 0.2, 0.4, 0.8, 1.6, 3.2, 6.4, 10.0]
    assert p.next_delay(10.0, uptime_s=31.0) == 0.1  # reset after 30 s up


def test_client_endpoint_of_wildcard_listen() -> None:
    assert client_endpoint("tcp/0.0.0.0:7447") == "tcp/127.0.0.1:7447"
    assert client_endpoint("tcp/127.0.0.1:9000") == "tcp/127.0.0.1:9000"


def _tree(pid: int) -> list[int]:
    try:
        return [pid] + [c.pid for c in psutil.Process(pid).children(recursive=True)]
    except psutil.NoSuchProcess:
        return []


def _kill_tree(pid: int) -> None:
    for p in reversed(_tree(pid)):
        try:
            psutil.Process(p).kill()
        except psutil.NoSuchProcess:
            pass


def _running(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def _up_cmd(port: int, *extra: str) -> list[str]:
    return [
        *RESIGHT,
        "up",
        "--listen",
        endpoint(port),
        "--add",
        f"echo_a={ECHO}",
        "--add",
        f"echo_b={ECHO}",
        "--only",
        "echo_a,echo_b",
        *extra,
    ]


def _env(tmp_path: Path, prefix: str) -> dict[str, str]:
    env = dict(os.environ)
    env.update(
        {
            "RESIGHT_RUN_DIR": str(tmp_path / "run"),
            "RESIGHT_DATA_DIR": str(tmp_path / "data"),
            "RESIGHT_BUS_KEY_PREFIX": prefix,
            "RESIGHT_ECHO_SPAWN_SLEEP_S": "60",
        }
    )
    return env


@pytest.mark.slow
def test_ctrl_c_leaves_no_process(tmp_path: Path) -> None:
    port, prefix = free_port(), unique_prefix("ctrlc")
    proc = subprocess.Popen(
        _up_cmd(port), env=_env(tmp_path, prefix), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")), daemon=True)  # type: ignore[union-attr]
    reader.start()
    node = Node(client_settings(endpoint(port), prefix))
    try:
        assert wait_until(lambda: {"echo_a", "echo_b", "launcher"} <= set(_alive_pids(node)), 20.0), lines
        # launcher + 2 children + 2 sleep grandchildren
        assert wait_until(lambda: len(_tree(proc.pid)) >= 5, 5.0), _tree(proc.pid)
        pids = _tree(proc.pid)
        names = {psutil.Process(p).name() for p in pids}
        assert "sleep" in names
    except BaseException:
        _kill_tree(proc.pid)  # a failed set-up must not leave the stack running
        raise
    finally:
        node.close()
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    code = proc.wait(timeout=8.0)
    took = time.monotonic() - t0
    reader.join(timeout=2.0)
    assert code == 0, lines
    assert took < 5.0, f"stop took {took:.2f} s"
    left = [p for p in pids if _running(p)]
    assert left == [], f"left behind: {left}"
    assert any(ln.startswith("[echo_a] ") for ln in lines)
    assert any(ln.startswith(f"router: tcp/127.0.0.1:{port}") for ln in lines)


@pytest.mark.slow
def test_detach_status_down(tmp_path: Path) -> None:
    port, prefix = free_port(), unique_prefix("detach")
    env = _env(tmp_path, prefix)
    env["RESIGHT_ECHO_SPAWN_SLEEP_S"] = "0"
    up = subprocess.run(_up_cmd(port, "--detach"), env=env, capture_output=True, text=True, timeout=30)
    assert up.returncode == 0, up.stderr
    pid_file = tmp_path / "run" / "launcher.pid"
    info = json.loads(pid_file.read_text())
    pids = _tree(int(info["pid"]))
    checked = False
    try:
        deadline = time.monotonic() + 20.0
        services: list[str] = []
        while time.monotonic() < deadline:
            st = subprocess.run(
                [*RESIGHT, "status", "--json", "--connect", endpoint(port), "--wait", "1.2"],
                env=env,
                capture_output=True,
                text=True,
                timeout=30,
            )
            doc = json.loads(st.stdout)  # exactly one JSON object
            services = sorted(s["service"] for s in doc["services"] if s["alive"])
            if services == ["echo_a", "echo_b", "launcher", "router"] and all(s["pid"] for s in doc["services"]):
                break
        assert services == ["echo_a", "echo_b", "launcher", "router"], st.stdout
        echo = next(s for s in doc["services"] if s["service"] == "echo_a")
        assert echo["pid"] in _tree(int(info["pid"]))
        assert {r["key"] for r in echo["rates"]} == {
            f"{prefix}/{keys.echo('echo_a', 'in')}",
            f"{prefix}/{keys.echo('echo_a', 'out')}",
        }
        pids = _tree(int(info["pid"]))
        assert len(pids) >= 3
        checked = True
    finally:
        down = subprocess.run([*RESIGHT, "down", "--json"], env=env, capture_output=True, text=True, timeout=30)
        if not checked:  # a failed check: make sure nothing of the stack is left
            _kill_tree(int(info["pid"]))
    result = json.loads(down.stdout)
    assert down.returncode == 0 and result["stopped"] is True and result["pid"] == info["pid"], down.stdout
    assert result["seconds"] < 6.0
    assert not pid_file.exists()
    assert [p for p in pids if psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE] == []
    log_text = (tmp_path / "run" / "launcher.log").read_text()
    assert "[echo_b] " in log_text
    again = subprocess.run([*RESIGHT, "down", "--json"], env=env, capture_output=True, text=True, timeout=30)
    assert again.returncode == 1 and json.loads(again.stdout)["stopped"] is False


def test_status_with_nothing_there_exits_1(capsys: pytest.CaptureFixture[str]) -> None:
    port = free_port()  # nobody listens there
    code = resight_main(["status", "--json", "--connect", endpoint(port), "--wait", "0.2"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 1
    assert doc["services"] == [] and "no router answering" in doc["error"]


@pytest.mark.parametrize(
    ("argv", "env", "names"),
    [
        (["up", "--profile", "moon"], {}, ["--profile / RESIGHT_PROFILE", "unknown profile 'moon'"]),
        (["up", "--listen", "tcp/127.0.0.1"], {}, ["--listen", "unparsable Zenoh endpoint"]),
        (["up", "--connect", "127.0.0.1:7447"], {}, ["--connect", "unparsable Zenoh endpoint"]),
        (["up"], {"RESIGHT_BUS_LISTEN": "tcp/localhost:99999"}, ["RESIGHT_BUS_LISTEN"]),
        (["up", "--only", "warp_drive"], {}, ["--only", "warp_drive"]),
        (["up", "--add", "nonsense"], {}, ["--add", "NAME=MODULE"]),
        (["up"], {"RESIGHT_DASHBOARD_PORT": "http"}, ["RESIGHT_DASHBOARD_PORT"]),
        (["status", "--connect", "tcp/:7447"], {}, ["unparsable Zenoh endpoint"]),
    ],
)
def test_bad_settings_name_the_setting(
    argv: list[str],
    env: dict[str, str],
    names: list[str],
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    code = resight_main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    for name in names:
        assert name in err, err


def test_dashboard_line_printed_when_in_profile(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """`dashboard: http://127.0.0.1:<RESIGHT_DASHBOARD_PORT>/` appears only when the dashboard runs."""
    from resight.launcher import cli_up

    dash_port = free_port()
    monkeypatch.setenv("RESIGHT_DASHBOARD_PORT", str(dash_port))
    monkeypatch.setenv("RESIGHT_RUN_DIR", str(tmp_path))
    assert cli_up.dashboard_port() == dash_port
    specs = cli_up.select_services("ground", "", [])
    assert [s.name for s in specs] == ["map_store", "renderer", "dashboard", "foxglove_bridge"]
    assert cli_up.dashboard_line(specs, dash_port) == f"dashboard: http://127.0.0.1:{dash_port}/"
    rover = cli_up.select_services("rover", "", [])
    assert cli_up.dashboard_line(rover, dash_port) is None
    # Foxglove's default connection is ws://127.0.0.1:8765: the bridge has it, the dashboard does not
    monkeypatch.delenv("RESIGHT_DASHBOARD_PORT")
    monkeypatch.delenv("RESIGHT_FOXGLOVE_PORT", raising=False)
    assert (cli_up.dashboard_port(), cli_up.foxglove_port()) == (8080, 8765)
    assert cli_up.foxglove_line(specs, 8765) == "foxglove: ws://127.0.0.1:8765"
    assert cli_up.foxglove_line(rover, 8765) is None


def test_listen_endpoint_in_use_fails_naming_the_setting(router: object, tmp_path: Path) -> None:
    busy = router.endpoint  # type: ignore[attr-defined]
    env = dict(os.environ, RESIGHT_RUN_DIR=str(tmp_path))
    proc = subprocess.run(
        [*RESIGHT, "up", "--router-only", "--listen", busy],
        env=env,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == 2, proc.stderr
    assert f"cannot open the router on {busy} (RESIGHT_BUS_LISTEN)" in proc.stderr


@pytest.mark.slow
def test_child_ignoring_sigterm_is_killed_and_stop_takes_under_5_s(tmp_path: Path) -> None:
    port, prefix = free_port(), unique_prefix("stuck")
    env = {"RESIGHT_BUS_KEY_PREFIX": prefix}
    specs = [
        ServiceSpec("stuck", ECHO, env={**env, "RESIGHT_ECHO_IGNORE_SIGTERM": "1"}),
        ServiceSpec("polite", ECHO, env=env),
    ]
    bus = router_settings(port).model_copy(update={"key_prefix": prefix})
    out = io.StringIO()
    launcher = Launcher(specs, bus, run_dir=tmp_path / "run", data_dir=tmp_path / "data", out=out)
    launcher.start()
    node = Node(client_settings(endpoint(port), prefix))
    try:
        assert wait_until(lambda: {"stuck", "polite"} <= _liveliness(node), 15.0), out.getvalue()
        assert wait_until(lambda: "ignoring SIGTERM" in out.getvalue(), 5.0)
    finally:
        node.close()
    pids = [p for p in launcher.pids().values() if p is not None]
    assert len(pids) == 3 and launcher.pids()["router"] is not None  # the two and the router
    t0 = time.monotonic()
    launcher.stop()
    took = time.monotonic() - t0
    assert 3.5 < took < 5.0, f"stop took {took:.2f} s"  # waited the 4 s grace period, then SIGKILL
    assert [p for p in pids if _running(p)] == []
    assert "[polite]" in out.getvalue() and "polite/0 stopped" in out.getvalue()
    assert "stuck/0 stopped" not in out.getvalue()


def test_bad_router_config_file_names_the_setting(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: 'router', listen: { endpoints: 42 } ")
    env = dict(os.environ, RESIGHT_RUN_DIR=str(tmp_path), RESIGHT_ROUTER_CONFIG_FILE=str(bad))
    proc = subprocess.run([*RESIGHT, "up", "--router-only"], env=env, capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2, proc.stderr
    assert "RESIGHT_ROUTER_CONFIG_FILE" in proc.stderr
    env["RESIGHT_ROUTER_CONFIG_FILE"] = str(tmp_path / "none.json5")
    proc = subprocess.run([*RESIGHT, "up", "--router-only"], env=env, capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and "RESIGHT_ROUTER_CONFIG_FILE: no such file" in proc.stderr


def test_a_child_dies_with_its_launcher_and_one_started_by_another_stops_at_once(tmp_path: Path) -> None:
    """PR_SET_PDEATHSIG asked by the child itself (no preexec function in the threaded launcher)."""
    ready = tmp_path / "ready"
    child = (
        "from resight.runtime import die_with_launcher; import sys, time; die_with_launcher(); "
        "len(sys.argv) > 1 and open(sys.argv[1], 'w').close(); time.sleep(60)"
    )
    # a "launcher" that starts the child with its own pid, then is killed with SIGKILL
    parent = (
        "import os, subprocess, sys, time\n"
        f"p = subprocess.Popen([sys.executable, '-c', {child!r}, {str(ready)!r}], "
        "env=dict(os.environ, RESIGHT_LAUNCHER_PID=str(os.getpid())))\n"
        f"open({str(tmp_path / 'pid')!r}, 'w').write(str(p.pid))\n"
        "time.sleep(60)\n"
    )
    launcher = subprocess.Popen([sys.executable, "-c", parent])
    pid_file = tmp_path / "pid"
    assert wait_until(lambda: pid_file.exists() and pid_file.read_text().isdigit(), 20.0)
    pid = int(pid_file.read_text())
    assert wait_until(ready.exists, 20.0)  # the child has asked for its signal
    assert _running(pid)
    launcher.kill()
    launcher.wait(10)
    assert wait_until(lambda: not _running(pid), 10.0), "the child outlived its launcher"
    # a child whose RESIGHT_LAUNCHER_PID is not its parent (that launcher is gone): it stops at once
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-c", child], env=dict(os.environ, RESIGHT_LAUNCHER_PID="1"), timeout=30)
    assert r.returncode == -signal.SIGTERM and time.monotonic() - t0 < 20.0


def test_launcher_id_default_is_the_host_and_its_router() -> None:
    assert default_launcher_id("a1b2c3d4e5f6", "rover.lan") == "rover-a1b2c3"
    assert default_launcher_id("ffee00", "we/ird*host") == "we_ird_host-ffee00"  # one key chunk
    assert default_launcher_id("123456789", "") == "host-123456"


def test_two_hosts_launchers_are_told_apart(tmp_path: Path) -> None:
    """Two routers joined as the rover and the ground station are (and as two network namespaces on one
    machine, which share a hostname): each launcher announces its own identity, both are listed."""
    prefix = unique_prefix("two-launchers")
    p1, p2 = free_port(), free_port()
    rover_bus = router_settings(p1).model_copy(update={"key_prefix": prefix})
    ground_bus = router_settings(p2).model_copy(update={"key_prefix": prefix, "connect": [endpoint(p1)]})
    rover = Launcher([], rover_bus, run_dir=tmp_path / "r", data_dir=tmp_path / "rd", out=io.StringIO())
    ground = Launcher([], ground_bus, run_dir=tmp_path / "g", data_dir=tmp_path / "gd", out=io.StringIO())
    rover.start()
    ground.start()
    node = Node(client_settings(endpoint(p2), prefix))
    try:
        assert rover.session is not None
        host = socket.gethostname().split(".")[0]
        assert rover.launcher_id == f"{host}-{str(rover.session.info.zid())[:6]}"
        assert rover.launcher_id != ground.launcher_id

        def launchers() -> set[str]:
            return {s.instance for s in collect(node, wait_s=0.0).services if s.service == "launcher" and s.alive}

        assert wait_until(lambda: launchers() == {rover.launcher_id, ground.launcher_id}, 10.0), launchers()
    finally:
        node.close()
        ground.stop()
        rover.stop()


def test_launcher_id_setting_is_used_and_checked(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RESIGHT_LAUNCHER_ID", "rover-a")
    assert launcher_id_setting() == "rover-a"
    monkeypatch.setenv("RESIGHT_LAUNCHER_ID", "rover/a")
    with pytest.raises(SetupError, match="RESIGHT_LAUNCHER_ID"):
        launcher_id_setting()
    monkeypatch.delenv("RESIGHT_LAUNCHER_ID")
    assert launcher_id_setting() is None


def test_the_simulator_beside_the_rover_profile() -> None:
    """``resight up --profile rover --add sim``: the rover host on the simulator (documented in the README)."""
    names = [s.name for s in select_services("rover", "", parse_added(["sim"]))]
    assert names == ["rover_sensing", "drone_link", "tracker", "mission", "sim"]
    names = [s.name for s in select_services("rover", "sim,rover_sensing", parse_added(["sim"]))]
    assert names == ["rover_sensing", "sim"]
    assert [s.name for s in select_services("sim", "", parse_added(["sim"]))].count("sim") == 1
    with pytest.raises(SetupError, match="--only: sim not in profile 'rover'"):
        select_services("rover", "sim", [])
    with pytest.raises(SetupError, match="give its name alone: --add sim"):
        parse_added(["sim=resight_sim"])


def test_a_standby_takes_over_a_killed_child_at_once_and_is_replaced(tmp_path: Path) -> None:
    """RESIGHT_LAUNCHER_SPARES: a warmed-up standby of echo_a waits on its stdin; killed, echo_a is back
    as that very process (no interpreter start, no imports) well within a second, a new standby follows,
    and a stop leaves neither behind. echo_b has none: it restarts the usual way."""
    port = free_port()
    prefix = unique_prefix("spares")
    out = io.StringIO()
    specs = [ServiceSpec(n, ECHO, env={"RESIGHT_BUS_KEY_PREFIX": prefix}) for n in ("echo_a", "echo_b")]
    bus = router_settings(port).model_copy(update={"key_prefix": prefix})
    launcher = Launcher(
        specs, bus, run_dir=tmp_path / "run", data_dir=tmp_path / "data", out=out, spares=["echo_a"], spare_delay_s=0.5
    )
    launcher.start()
    node = Node(client_settings(endpoint(port), prefix))
    try:
        assert wait_until(lambda: {"echo_a", "echo_b"} <= _liveliness(node), 15.0), out.getvalue()
        assert wait_until(lambda: "echo_a standing by" in out.getvalue(), 15.0), out.getvalue()
        assert launcher.health_counters()["launcher.spares_ready"] == 1.0
        spare = launcher.children["echo_a"].spare
        assert spare is not None and launcher.children["echo_b"].spare is None
        from resight.launcher.standby import may_leave_idle

        # standing by, it takes only CPU nobody else wants (where it may leave SCHED_IDLE again)
        idle = may_leave_idle()
        assert (os.sched_getscheduler(spare.pid) == os.SCHED_IDLE) == idle
        old = launcher.pids()["echo_a"]
        assert old is not None
        os.kill(old, signal.SIGKILL)
        # the standby itself is echo_a now (how fast that is: resight eval chaos measures it)
        assert wait_until(lambda: launcher.pids()["echo_a"] == spare.pid, 10.0)
        assert wait_until(lambda: "echo_a" in _liveliness(node) and _alive_pids(node).get("echo_a") == spare.pid, 15.0)
        assert launcher.health_counters()["launcher.takeovers"] == 1.0
        # taken over, every thread of it at normal priority
        tids = [int(t) for t in os.listdir(f"/proc/{spare.pid}/task")]
        assert tids and all(os.sched_getscheduler(t) == os.SCHED_OTHER for t in tids)
        assert "standby taking over" in out.getvalue()
        # a new standby, another process
        assert wait_until(lambda: (c := launcher.children["echo_a"].spare) is not None and c.pid != spare.pid, 10.0)
        new_spare = launcher.children["echo_a"].spare
        assert new_spare is not None
    finally:
        node.close()
        launcher.stop()
    for pid in (spare.pid, new_spare.pid):
        assert not psutil.pid_exists(pid) or psutil.Process(pid).status() == psutil.STATUS_ZOMBIE


def test_spares_setting_all_none_list_and_a_wrong_name(monkeypatch: pytest.MonkeyPatch) -> None:
    from resight.launcher.cli_up import spares_setting

    names = ["sim", "tracker", "mission"]
    monkeypatch.delenv("RESIGHT_LAUNCHER_SPARES", raising=False)
    assert spares_setting(names) == (["tracker", "mission"], 10.0)  # all but the simulator
    monkeypatch.setenv("RESIGHT_LAUNCHER_SPARES", "none")
    assert spares_setting(names)[0] == []
    monkeypatch.setenv("RESIGHT_LAUNCHER_SPARES", "mission")
    monkeypatch.setenv("RESIGHT_LAUNCHER_SPARE_DELAY_S", "2.5")
    assert spares_setting(names) == (["mission"], 2.5)
    monkeypatch.setenv("RESIGHT_LAUNCHER_SPARES", "mission,renderer")
    with pytest.raises(SetupError, match="renderer not in this stack"):
        spares_setting(names)
    monkeypatch.setenv("RESIGHT_LAUNCHER_SPARES", "all")
    monkeypatch.setenv("RESIGHT_LAUNCHER_SPARE_DELAY_S", "soon")
    with pytest.raises(SetupError, match="SPARE_DELAY_S"):
        spares_setting(names)
