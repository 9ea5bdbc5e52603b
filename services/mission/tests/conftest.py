import pytest
from resight.testing.fixtures import bus, free_port, key_prefix, make_node, router  # noqa: F401


@pytest.fixture(autouse=True)
def _run_dir(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every test its own RESIGHT_RUN_DIR: a mission checkpoint never crosses tests."""
    monkeypatch.setenv("RESIGHT_RUN_DIR", str(tmp_path_factory.mktemp("run")))
