"""`forksight serve gateway`: bus subscribers + SQLite writer + HTTP API in one process."""

from __future__ import annotations

import logging
from typing import Any

import uvicorn

from forksight.bus.runner import setup_logging
from services.gateway.api import create_app
from services.gateway.core import Gateway

log = logging.getLogger("forksight.gateway")


def run(cfg: dict[str, Any], host: str | None = None, port: int | None = None) -> None:
    setup_logging(f"gateway[{cfg['site']}]")
    g = cfg["gateway"]
    gw = Gateway(cfg)  # opens the Zenoh session here, in the serving process
    app = create_app(gw)
    server = uvicorn.Server(
        uvicorn.Config(
            app,
            host=host or g["host"],
            port=int(port or g["port"]),
            log_level="warning",
            access_log=False,
            lifespan="off",
        )
    )
    log.info("HTTP on http://%s:%s (db %s)", host or g["host"], port or g["port"], g["db"])
    try:
        server.run()  # uvicorn handles SIGTERM/SIGINT and returns
    finally:
        gw.close()
        log.info("gateway stopped")
