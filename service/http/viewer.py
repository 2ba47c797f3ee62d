"""The plan viewer at GET / and a self-hosted Swagger UI at /docs, both working offline.

Everything the page needs is under service/http/static/: index.html, viewer.css, viewer.js and the
vendored uPlot and swagger-ui-dist (each with its LICENSE and VERSION). The app is created with
``docs_url=None`` and ``mount_viewer(app)`` adds ``/``, ``/docs``, ``/static`` and the ready
requests the page offers (``/viewer/presets.json``).
"""

from __future__ import annotations

import logging
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse
from fastapi.staticfiles import StaticFiles

from planners import paper
from service.contract.plan_request import PLAN_EXAMPLE
from service.controllers.decomposition import table3_options
from service.controllers.registry import REGISTRY

STATIC = Path(__file__).parent / "static"
SWAGGER = "/static/vendor/swagger-ui"
log = logging.getLogger("mecaplan")


def presets() -> dict:
    """The ready requests: the paper's case study and Table 3 (origin to each destination)."""
    table3 = {
        f"Table 3 {name}: (0, 0) to ({x:g}, {y:g})": {
            "start": {"x": 0.0, "y": 0.0, "theta": 0.0},
            "goal": {"x": x, "y": y},
            **table3_options(),
        }
        for name, (x, y) in paper.TABLE3_DESTINATIONS.items()
    }
    return {"Case study (paper section 2.1)": PLAN_EXAMPLE} | table3


def mount_viewer(app: FastAPI) -> None:
    """Adds the viewer and the offline /docs to an app created with docs_url=None."""
    if app.docs_url:
        log.warning("create the app with docs_url=None: %s still loads Swagger UI from a CDN",
                    app.docs_url)
    if not (STATIC / "index.html").is_file():
        log.warning("viewer assets missing under %s; GET / will answer 404", STATIC)
    app.mount("/static", StaticFiles(directory=STATIC, check_dir=False), name="static")
    ready = presets()

    @app.get("/", include_in_schema=False)
    async def viewer() -> FileResponse:
        return FileResponse(STATIC / "index.html", media_type="text/html")

    @app.get("/viewer/presets.json", include_in_schema=False)
    async def viewer_presets() -> dict:
        return ready

    @app.get("/viewer/controllers.json", include_in_schema=False)
    async def viewer_controllers() -> dict:
        """The registry as the page draws it: each controller's colour, and the name of its
        corners when its waypoints are drawn (the staircase)."""
        return {p.name: {"color": p.color, "corners": p.corners} for p in REGISTRY}

    @app.get("/docs", include_in_schema=False)
    async def docs(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "").rstrip("/")
        return get_swagger_ui_html(
            openapi_url=root + (app.openapi_url or "/openapi.json"),
            title=f"{app.title} - Swagger UI",
            swagger_js_url=f"{root}{SWAGGER}/swagger-ui-bundle.js",
            swagger_css_url=f"{root}{SWAGGER}/swagger-ui.css",
            swagger_favicon_url=f"{root}{SWAGGER}/favicon-32x32.png",
            swagger_ui_parameters=app.swagger_ui_parameters,
        )
