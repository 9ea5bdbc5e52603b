"""The package boundaries the architecture promises, checked.

- Every service's ``service`` module (what a deployment imports) loads no simulator module, no other
  service and no evaluation code: one fresh interpreter per service lists the ``resight_*`` modules
  its import loaded.
- Every workspace package declares exactly the distributions its source imports (no more, no fewer):
  the imports are read from the source with ``ast`` (function-level imports included) and mapped to
  their distributions with ``importlib.metadata``.
"""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
import tomllib
from importlib import metadata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

SERVICES = ["rover_sensing", "map_store", "renderer", "drone_link", "tracker", "mission", "foxglove_bridge"]

PROBE = r"""
import importlib, json, sys, time
t0 = time.perf_counter()
importlib.import_module(sys.argv[1])
dt = time.perf_counter() - t0
print(json.dumps({"seconds": dt, "modules": sorted(m for m in sys.modules if m.startswith("resight_"))}))
"""


def loaded_by(module: str) -> list[str]:
    out = subprocess.run([sys.executable, "-c", PROBE, module], capture_output=True, text=True, timeout=120, check=True)
    return list(json.loads(out.stdout)["modules"])


@pytest.mark.parametrize("service", SERVICES + ["dashboard"])
def test_a_service_module_loads_only_its_own_package(service: str) -> None:
    pkg = f"resight_{service}"
    module = f"{pkg}.app" if service == "dashboard" else f"{pkg}.service"
    mods = loaded_by(module)
    assert module in mods
    foreign = [m for m in mods if m.split(".")[0] != pkg]
    assert foreign == [], f"importing {module} loads {foreign}"


def _imports(src: Path) -> set[str]:
    names: set[str] = set()
    for path in src.rglob("*.py"):
        if "/v1/" in path.as_posix():  # generated protobuf code
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return names


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _names(deps: list[str]) -> set[str]:
    return {_norm(re.split(r"[ <>=!~;\[]", d, maxsplit=1)[0]) for d in deps}


def _declared(pyproject: Path) -> tuple[set[str], set[str]]:
    """(dependencies, optional dependencies of the extras) of a package."""
    project = tomllib.loads(pyproject.read_text())["project"]
    extras = [d for group in project.get("optional-dependencies", {}).values() for d in group]
    return _names(project.get("dependencies", [])), _names(extras)


PACKAGES = sorted(
    p.parent for p in [*ROOT.glob("services/*/pyproject.toml"), *ROOT.glob("*/pyproject.toml")] if p.parent != ROOT
) + [ROOT / "libs" / "resight"]


def _workspace_modules() -> dict[str, list[str]]:
    """Top-level module → distribution of the workspace's own (editable) packages."""
    out: dict[str, list[str]] = {}
    for pkg in PACKAGES:
        name = tomllib.loads((pkg / "pyproject.toml").read_text())["project"]["name"]
        for d in (pkg / "src").iterdir():
            if d.is_dir() and not d.name.startswith("."):
                out[d.name] = [name]
    return out


@pytest.mark.parametrize("package", PACKAGES, ids=lambda p: p.name)
def test_a_package_declares_exactly_what_it_imports(package: Path) -> None:
    dists = {**metadata.packages_distributions(), **_workspace_modules()}
    stdlib = sys.stdlib_module_names
    own = {p.name for p in (package / "src").iterdir() if p.is_dir() and not p.name.startswith(".")}
    used: set[str] = set()
    unknown: list[str] = []
    declared, optional = _declared(package / "pyproject.toml")
    for name in _imports(package / "src") - own - stdlib - {"__future__"}:
        found = dists.get(name)
        if not found:
            # an optional extra's module (a camera's driver) need not be installed
            (used.add(_norm(name)) if _norm(name) in optional else unknown.append(name))
            continue
        used |= {_norm(d) for d in found}
    assert unknown == [], f"{package.name} imports modules of no installed distribution: {unknown}"
    # opencv-python-headless provides cv2 (the workspace overrides opencv-python away)
    used = {"opencv-python-headless" if d == "opencv-python" else d for d in used}
    undeclared = sorted(used - declared - optional)
    assert undeclared == [], f"{package.name} imports undeclared {undeclared}"
    assert sorted(declared - used) == [], f"{package.name} declares unused {sorted(declared - used)}"
