"""Property-based requests generated from the OpenAPI spec (schemathesis, in-process ASGI): no input
makes the server fail. 5xx is allowed only as the documented 503/504 of a control whose service is
not running (this test runs no services), always with a ``detail``. Each request is sent twice:
with the generated credentials and with the right token, so validation behind the auth is reached."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis.errors import Unsatisfiable
from resight.bus.node import Node
from resight_dashboard.app import create_app
from resight_dashboard.settings import DashboardSettings
from resight_dashboard.testing import AUTH, TOKEN
from schemathesis import GenerationMode

MAX_EXAMPLES = 12


@pytest.fixture
def api_schema(make_node: Callable[..., Node], tmp_path: Path) -> Iterator[Any]:
    s = DashboardSettings(token=TOKEN, command_timeout_s=0.3, drone_command_timeout_s=0.3, recorder=False)
    app = create_app(s, make_node(), recordings_dir=tmp_path)
    (tmp_path / "a.mcap").write_bytes(b"\x89MCAP0\r\n")
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)  # runs the app's lifespan
    yield schema
    app.state.dash.bridge.close()


def _check(response: Any, case: Any, failures: list[str]) -> None:
    code = response.status_code
    documented = code in (503, 504) and case.method.upper() == "POST"
    if code >= 500 and not documented:
        failures.append(f"{case.method} {case.formatted_path} -> {code}: {response.text[:300]}")
    if code in (503, 504) and "detail" not in response.json():
        failures.append(f"{case.method} {case.formatted_path} -> {code} without a detail")


def _run(op: Any, strategy: Any, statuses: dict[str, set[int]], failures: list[str]) -> None:
    @given(case=strategy)
    @settings(max_examples=MAX_EXAMPLES, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    def run(case: Any) -> None:
        for headers in (None, {**(case.headers or {}), **AUTH}):
            r = case.call(headers=headers)
            statuses.setdefault(op.label, set()).add(r.status_code)
            _check(r, case, failures)

    try:
        run()
    except Unsatisfiable:  # nothing to make invalid (an operation without parameters or body)
        statuses.setdefault(op.label, set())


@pytest.mark.slow
def test_no_server_errors(api_schema: Any) -> None:
    failures: list[str] = []
    statuses: dict[str, set[int]] = {}
    operations = [r.ok() for r in api_schema.get_all_operations()]
    assert len(operations) >= 18, [op.label for op in operations]
    for op in operations:
        # Random ids (mostly unknown → 404), and the known id "0" so the bodies reach the handlers;
        # valid and invalid (negative) data.
        ids = {p.name: "0" for p in op.path_parameters if p.name.endswith("_id")}
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
            for path_parameters in (None, ids or None):
                strategy = op.as_strategy(generation_mode=mode, path_parameters=path_parameters)
                _run(op, strategy, statuses, failures)
    assert not failures, "\n".join(failures[:20])
    # The generated requests did reach past the token check into validation and the handlers.
    assert 422 in statuses["POST /api/rovers/{rover_id}/drive"]
    assert statuses["POST /api/drones/{drone_id}/land"] & {404, 503}
