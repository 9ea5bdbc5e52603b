"""``python -m resight_renderer``: the renderer queryable (settings: ``RESIGHT_RENDERER_*``)."""

from __future__ import annotations

from resight.render import warmup
from resight.runtime import run_service

from resight_renderer.service import RendererService
from resight_renderer.settings import RendererSettings


def main() -> None:
    settings = RendererSettings()
    run_service("renderer", lambda node: RendererService(node, settings), prepare=warmup)


if __name__ == "__main__":
    main()
