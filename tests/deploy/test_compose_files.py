"""compose.yaml and deploy/Dockerfile agree with the launcher's services and with the code they package.

`make compose-test` runs the stack for real (Docker, one mission); these checks are what can be said
without a Docker engine: one image per service built from its own target, everything on loopback, the
serial line as TCP with settings the services accept, each image leaving out only what its service
never imports, and the stand-in router answering the healthcheck's REST query.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tomllib
import urllib.request
from pathlib import Path

import pytest
import yaml
import zenoh
from resight.launcher.profiles import SERVICES
from resight.testing.bus import client_settings, free_port, wait_until

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
DOCKERFILE = (DEPLOY / "Dockerfile").read_text()


@pytest.fixture(scope="module")
def compose() -> dict[str, dict[str, dict[str, object]]]:
    data = yaml.safe_load((ROOT / "compose.yaml").read_text())
    assert isinstance(data, dict)
    return data


def _stage(name: str) -> str:
    """The text of one Dockerfile stage, from its FROM to the next one."""
    m = re.search(rf"^FROM \S+ AS {re.escape(name)}\n(.*?)(?=^FROM |\Z)", DOCKERFILE, re.M | re.S)
    assert m, f"deploy/Dockerfile has no stage {name!r}"
    return m.group(1)


def test_every_service_has_its_own_image_from_its_own_target(compose: dict[str, dict[str, dict[str, object]]]) -> None:
    services = compose["services"]
    assert set(services) == set(SERVICES) | {"router"}
    images = set()
    for name, spec in SERVICES.items():
        svc = services[name]
        assert svc["command"] == ["python", "-m", spec.module], name
        build = svc["build"]
        assert isinstance(build, dict)
        assert build["dockerfile"] == "deploy/Dockerfile" and build["target"] == name, name
        assert build["network"] == "host", name  # there is no container network to build on
        images.add(svc["image"])
        stage = _stage(name)
        assert f"COPY --from=venv-{name} /app/.venv /app/.venv" in stage, name
        assert f'CMD ["python", "-m", "{spec.module}"]' in stage, name
        assert "USER 10001" in stage, name  # numeric (hadolint DL3066)
        env = svc["environment"]
        assert isinstance(env, dict)
        assert env["RESIGHT_BUS_MODE"] == "client" and env["RESIGHT_BUS_CONNECT"] == "tcp/127.0.0.1:7447", name
        assert svc["depends_on"] == {"router": {"condition": "service_healthy"}}, name
        assert svc["stop_signal"] == "SIGTERM" and svc["init"] is True, name
    # one image per service: no two services share an image (compose built the one image eight times)
    assert len(images) == len(SERVICES)


# packages an image may leave out, by the module they install, when the service never imports them:
# numba (with llvmlite) is resight.render's kernel and the simulator's, av is resight.video's decoder,
# the rest are Open3D's Jupyter widgets (its import and its ray caster never load them)
MAY_LEAVE_OUT = {
    "numba": "numba", "llvmlite": "llvmlite", "av": "av", "opencv-python-headless": "cv2",
    "ipywidgets": "ipywidgets", "widgetsnbextension": "widgetsnbextension",
    "jupyterlab-widgets": "jupyterlab_widgets", "ipython": "IPython",
    "ipython-pygments-lexers": "ipython_pygments_lexers", "jedi": "jedi", "parso": "parso",
    "matplotlib-inline": "matplotlib_inline", "pexpect": "pexpect", "ptyprocess": "ptyprocess",
    "prompt-toolkit": "prompt_toolkit", "wcwidth": "wcwidth", "stack-data": "stack_data",
    "executing": "executing", "asttokens": "asttokens", "pure-eval": "pure_eval", "comm": "comm",
    "traitlets": "traitlets", "jupyter-core": "jupyter_core", "nbformat": "nbformat",
    "fastjsonschema": "fastjsonschema", "jsonschema": "jsonschema",
    "jsonschema-specifications": "jsonschema_specifications", "referencing": "referencing",
    "rpds-py": "rpds", "pygments": "pygments", "configargparse": "configargparse",
    # filterpy's plotting: matplotlib and what it pulls in
    "matplotlib": "matplotlib", "pillow": "PIL", "fonttools": "fontTools", "kiwisolver": "kiwisolver",
    "contourpy": "contourpy", "cycler": "cycler", "pyparsing": "pyparsing", "python-dateutil": "dateutil",
}  # fmt: skip
# what a service imports after its start (lazily), checked with its start-up import
LATER_IMPORTS = {"tracker": ["filterpy.kalman", "filterpy.common"]}


# the shared library's heavy dependencies are its extras (libs/resight/pyproject.toml): a service's venv
# holds one only when the service asks for the extra (resight[render]) or declares the package itself
EXTRAS = {"render": ("numba", "llvmlite"), "video": ("av",), "image": ("opencv-python-headless",)}


def _not_installed(name: str) -> set[str]:
    """The heavy packages a service's venv does not get from its dependencies (its pyproject)."""
    project = ROOT / ("dashboard" if name == "dashboard" else f"services/{name}") / "pyproject.toml"
    deps = tomllib.loads(project.read_text())["project"]["dependencies"]
    asked = {x.strip() for d in deps if d.startswith("resight[") for x in d[8 : d.index("]")].split(",")}
    declared = {re.split(r"[ <>=!~;\[]", d, maxsplit=1)[0] for d in deps}
    heavy = {p for extra, pkgs in EXTRAS.items() if extra not in asked for p in pkgs}
    return {p for p in heavy if p not in declared and not (p == "llvmlite" and "numba" in declared)}


def test_venvs_hold_each_service_and_leave_out_only_what_it_never_imports() -> None:
    lib = tomllib.loads((ROOT / "libs/resight/pyproject.toml").read_text())["project"]
    base = {re.split(r"[ <>=!~;\[]", d, maxsplit=1)[0] for d in lib["dependencies"]}
    assert base.isdisjoint({"numba", "av", "opencv-python-headless"}), base  # extras, not every service's
    assert {k: tuple(lib["optional-dependencies"][k]) for k in EXTRAS} == {
        "render": ("numba>=0.60",),
        "video": ("av>=12",),
        "image": ("opencv-python-headless>=4.10",),
    }
    for name in SERVICES:
        stage = _stage(f"venv-{name}")
        package = "resight-" + name.replace("_", "-")
        assert f"uv sync --frozen --no-dev --no-editable --package {package}" in stage, name
        flags = set(re.findall(r"--no-install-package (\S+)", stage))
        assert flags <= set(MAY_LEAVE_OUT), (name, flags - set(MAY_LEAVE_OUT))
        left_out = flags | _not_installed(name)
        src = ROOT / ("dashboard" if name == "dashboard" else f"services/{name}") / "src"
        code = "\n".join(p.read_text() for p in src.rglob("*.py"))
        if "numba" in left_out:
            assert "llvmlite" in left_out, name
            renders = r"^\s*(import numba|from numba|from resight\.render|import resight\.render)"
            assert not re.search(renders, code, re.M), name
        if "av" in left_out:
            decodes = r"^\s*(import av|from resight import .*\bvideo\b|from resight\.video)"
            assert not re.search(decodes, code, re.M), name
        if "opencv-python-headless" in left_out:
            assert not re.search(r"^\s*(import cv2|from cv2)", code, re.M), name
        if left_out:
            # and nothing the service loads at start imports them
            blocked = ";".join(f"sys.modules[{MAY_LEAVE_OUT[p]!r}] = None" for p in sorted(left_out))
            modules = [SERVICES[name].module + (".app" if name == "dashboard" else ".service")]
            modules += LATER_IMPORTS.get(name, [])
            run = subprocess.run(
                [sys.executable, "-c", f"import sys; {blocked}; import {', '.join(modules)}"],
                capture_output=True,
                text=True,
            )
            assert run.returncode == 0, (name, run.stderr[-2000:])
    # the simulator alone imports Open3D and draws with GL: only its image installs their system libraries
    for lib in ("libegl1=", "libgl1-mesa-dri=", "libusb-1.0-0="):
        assert lib in _stage("sim")
        assert DOCKERFILE.count(lib) == 1, lib
    # numba's services run on OpenMP: libgomp in the runtime they start from, and only there
    assert "libgomp1=" in _stage("runtime-numba") and DOCKERFILE.count("libgomp1=") == 1
    for name in SERVICES:
        base = "runtime" if name in ("drone_link", "dashboard", "foxglove_bridge") else "runtime-numba"
        assert f"FROM {base} AS {name}\n" in DOCKERFILE, name


def test_apt_versions_pinned_and_caches_writable() -> None:
    for dockerfile in (DEPLOY / "Dockerfile", DEPLOY / "stand-in/zenoh/Dockerfile"):
        text = dockerfile.read_text().replace("\\\n", " ")
        for install in re.findall(r"apt-get install ([^&\n]*)", text):
            pkgs = [w for w in install.split() if not w.startswith("-")]
            assert pkgs and all("=" in p for p in pkgs), (dockerfile.name, pkgs)  # hadolint DL3008
    runtime = _stage("runtime")
    assert "NUMBA_CACHE_DIR=/var/cache/resight/numba" in runtime and "XDG_CACHE_HOME=/var/cache/resight" in runtime
    assert "chown -R 10001:0 /run/resight /data /var/cache/resight" in runtime


def test_services_start_from_the_runtime_base_and_build_tools_stay_in_the_builder(
    compose: dict[str, dict[str, dict[str, object]]],
) -> None:
    # the services' base is its own build argument, the build image by default (the official image has
    # pip); compose passes it on, and make compose-test sets it to the stand-in's pip-less twin
    assert "ARG PYTHON_IMAGE=python:3.11-slim-bookworm\nARG RUNTIME_IMAGE=${PYTHON_IMAGE}\n" in DOCKERFILE
    assert re.findall(r"^FROM (\S+) AS runtime$", DOCKERFILE, re.M) == ["${RUNTIME_IMAGE}"]
    assert re.findall(r"^FROM \$\{PYTHON_IMAGE\} AS (\S+)$", DOCKERFILE, re.M) == ["builder"]
    for name in SERVICES:
        build = compose["services"][name]["build"]
        assert isinstance(build, dict)
        assert build["args"] == {"RUNTIME_IMAGE": "${RESIGHT_RUNTIME_IMAGE:-python:3.11-slim-bookworm}"}, name
    script = (DEPLOY / "compose-test.sh").read_text()
    assert "export RESIGHT_RUNTIME_IMAGE=resight/python-runtime:3.11-bookworm" in script
    stand_in = (DEPLOY / "stand-in/base.sh").read_text()
    runtime = re.search(r"^  runtime\)\n    include=(\S+)", stand_in, re.M)
    assert runtime and "pip" not in runtime.group(1) and "venv" not in runtime.group(1)
    # slim-venv's strip comes from binutils, installed in the builder alone
    assert "binutils=" in _stage("builder") and DOCKERFILE.count("binutils=") == 1


def test_everything_on_loopback(compose: dict[str, dict[str, dict[str, object]]]) -> None:
    for name, svc in compose["services"].items():
        assert svc["network_mode"] == "host", name
        assert "ports" not in svc, name  # nothing published: it all listens on 127.0.0.1 already
    router = compose["services"]["router"]
    command = router["command"]
    assert isinstance(command, list)
    assert str(router["image"]).startswith("eclipse/zenoh:")
    assert "--no-multicast-scouting" in command
    assert command[command.index("-l") + 1] == "tcp/127.0.0.1:7447"
    assert command[command.index("--rest-http-port") + 1] == "127.0.0.1:8000"
    health = router["healthcheck"]
    assert isinstance(health, dict) and "http://127.0.0.1:8000/@/*/router" in str(health["test"])
    dash = compose["services"]["dashboard"]["environment"]
    assert isinstance(dash, dict) and dash["RESIGHT_DASHBOARD_HOST"] == "127.0.0.1"


def test_dashboard_token_reaches_the_container(compose: dict[str, dict[str, dict[str, object]]]) -> None:
    env = compose["services"]["dashboard"]["environment"]
    assert isinstance(env, dict)
    # a pass-through entry (no value): compose copies it from the shell or the --env-file into the container;
    # `${RESIGHT_DASHBOARD_TOKEN}` would only fill this file, and an empty default would be a too-short token
    assert "RESIGHT_DASHBOARD_TOKEN" in env and env["RESIGHT_DASHBOARD_TOKEN"] is None


def test_serial_line_crosses_containers_as_tcp(
    compose: dict[str, dict[str, dict[str, object]]], monkeypatch: pytest.MonkeyPatch
) -> None:
    from resight_rover_sensing.settings import RoverSensingSettings
    from resight_sim.settings import SimSettings

    sim_env = compose["services"]["sim"]["environment"]
    rover_env = compose["services"]["rover_sensing"]["environment"]
    assert isinstance(sim_env, dict) and isinstance(rover_env, dict)
    for key, value in {**sim_env, **rover_env}.items():
        if key.startswith(("RESIGHT_SIM_", "RESIGHT_ROVER_SENSING_")):
            monkeypatch.setenv(key, str(value))
    sim, rover = SimSettings(), RoverSensingSettings()
    assert sim.serial and sim.serial_link == "tcp"
    assert rover.base == "serial" and rover.serial_port == f"socket://{sim.serial_host}:{sim.serial_tcp_port}"


def test_stand_in_router_answers_the_healthcheck_and_rest_gets() -> None:
    """deploy/stand-in/zenoh/router.py with zenohd's flags: the admin answer the healthcheck asks, a get of
    a key a client session answers, and its clients reach each other through it."""
    port, rest = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = subprocess.Popen(
        [sys.executable, str(DEPLOY / "stand-in/zenoh/router.py"), "-l", endpoint, "--no-multicast-scouting"]
        + ["--rest-http-port", f"127.0.0.1:{rest}"],
        stderr=subprocess.PIPE,
    )
    session = None
    try:

        def admin() -> list[dict[str, object]] | None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{rest}/@/*/router", timeout=1) as r:
                    data: list[dict[str, object]] = json.load(r)
                    return data
            except OSError:
                return None

        assert wait_until(admin, timeout_s=15.0, period_s=0.2), "the stand-in router's REST answer never came"
        answer = admin()
        assert isinstance(answer, list) and len(answer) == 1
        value = answer[0]["value"]
        assert isinstance(value, dict) and value["listen"] == [endpoint]
        assert answer[0]["key"] == f"@/{value['zid']}/router"

        session = zenoh.open(client_settings(endpoint).zenoh_config())
        session.declare_queryable("demo/answer", lambda q: q.reply("demo/answer", json.dumps({"x": 42})))

        def get() -> list[dict[str, object]]:
            with urllib.request.urlopen(f"http://127.0.0.1:{rest}/demo/answer", timeout=5) as r:
                data: list[dict[str, object]] = json.load(r)
                return data

        # the queryable's declaration reaches the router a moment after it is made
        assert wait_until(get, timeout_s=10.0, period_s=0.1), "the REST get never reached the queryable"
        got = get()
        assert got == [{"key": "demo/answer", "value": {"x": 42}, "encoding": got[0]["encoding"]}]
    finally:
        if session is not None:
            session.close()
        proc.terminate()
        _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err.decode()[-2000:]
