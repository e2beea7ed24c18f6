"""The ops dashboard (issue 8): static pages served by the gateway at ``/``.

The pages only read the gateway's HTTP API (``/api/v1/…``; the extra endpoints they need live
in ``services/gateway/dashboard_api.py``). Charts use the Plotly.js bundled with the installed
``plotly`` Python package, so nothing is fetched from the internet.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi import FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

HERE = Path(__file__).resolve().parent
PAGES = {
    "/": "overview.html",
    "/live": "live.html",
    "/map": "map.html",
    "/qualification": "qualification.html",
}


def plotly_js() -> Path:
    import plotly

    p = Path(plotly.__file__).parent / "package_data" / "plotly.min.js"
    if not p.is_file():
        raise FileNotFoundError(f"{p}: the plotly package has no bundled plotly.min.js")
    return p


def mount(app: FastAPI, gw: Any) -> None:
    """Add the dashboard API and pages to the gateway app (called from ``create_app``)."""
    from services.gateway import dashboard_api

    dashboard_api.include(app, gw)
    pages = HERE / "pages"
    js = plotly_js()

    def page(name: str):
        def handler() -> FileResponse:
            return FileResponse(pages / name, media_type="text/html",
                                headers={"Cache-Control": "no-cache"})

        return handler

    for route, name in PAGES.items():
        app.add_api_route(route, page(name), methods=["GET"], include_in_schema=False)
    app.add_api_route("/decisions/{decision_id}", page("decision.html"), methods=["GET"],
                      include_in_schema=False)
    app.add_api_route(
        "/static/vendor/plotly.min.js",
        lambda: FileResponse(js, media_type="text/javascript",
                             headers={"Cache-Control": "public, max-age=86400"}),
        methods=["GET"], include_in_schema=False,
    )
    app.add_api_route(
        "/favicon.ico",
        lambda: FileResponse(HERE / "static" / "favicon.svg", media_type="image/svg+xml"),
        methods=["GET"], include_in_schema=False,
    )
    app.mount("/static", StaticFiles(directory=HERE / "static"), name="dashboard-static")
