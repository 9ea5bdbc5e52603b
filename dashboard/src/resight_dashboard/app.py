"""The dashboard's FastAPI app: a live page, read-only views, and guarded controls.

Build it with :func:`create_app` (settings are never built at import). Views need no token; every
control needs ``Authorization: Bearer <token>`` and is logged with who and what. The routes live in
``api/routes/<concern>.py``, what they depend on in ``deps.py``, their bodies in ``schemas.py``, the bus
side in ``bridge/``, the page in ``static/`` (``static/js/topics.js`` lists the live stream's topics).
"""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles
from resight.bus.node import Node
from resight.settings import EnvSettings

from resight_dashboard.api.routes import controls, images, live, recordings, views
from resight_dashboard.deps import lifespan, make_dash
from resight_dashboard.settings import DashboardSettings

STATIC = Path(__file__).parent / "static"
DESCRIPTION = (
    "Live view of the resight bus (rover RGB-D, drone video, renderer's view, top-down map, mission, service "
    "health) and guarded controls. Views need no token; every control needs `Authorization: Bearer <token>` "
    "and is logged with the operator (`X-Operator`) and the action."
)


def create_app(
    settings: DashboardSettings,
    node: Node | None = None,
    *,
    env: EnvSettings | None = None,
    token: str | None = None,
    recordings_dir: Path | None = None,
) -> FastAPI:
    """The dashboard app. With ``node`` the app uses that bus session (and does not close it);
    without, it opens one from ``BusSettings()`` at start-up and closes it at shutdown.

    Raises :class:`resight_dashboard.settings.UnsafeSettings` outside development with no token.
    """
    app = FastAPI(title="resight dashboard", version="0.1.0", description=DESCRIPTION, lifespan=lifespan)
    app.state.dash = make_dash(settings, node, env=env, token=token, recordings_dir=recordings_dir)
    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    for r in (views.router, images.router, recordings.router, controls.router, live.router):
        app.include_router(r)
    return app
