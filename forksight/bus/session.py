"""Zenoh sessions from config: explicit endpoints, multicast scouting off.

Open sessions only *after* the process has started (never before ``os.fork()``: a forked
child of a process holding a session hangs); spawn helpers with ``subprocess``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import zenoh


def zenoh_config(
    mode: str,
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    base_file: str | Path | None = None,
) -> zenoh.Config:
    """A Config (optionally from a JSON5 base file) with exactly the endpoints given and no
    multicast discovery; gossip only for peers/routers."""
    if mode not in ("client", "peer", "router"):
        raise ValueError(f"zenoh mode must be client, peer or router, got {mode!r}")
    conf = zenoh.Config.from_file(str(base_file)) if base_file else zenoh.Config()
    settings: dict[str, Any] = {
        "mode": mode,
        "connect/endpoints": list(connect or []),
        "listen/endpoints": list(listen or []),
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": mode != "client",
    }
    if mode == "client":
        # Keep retrying the router so services may start before it (compose, restarts).
        settings["connect/timeout_ms"] = -1
    for key, value in settings.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def open_session(cfg: dict[str, Any]) -> zenoh.Session:
    z = cfg["zenoh"]
    return zenoh.open(zenoh_config(z["mode"], z["connect"], z["listen"], z.get("config_file")))


def open_router(cfg: dict[str, Any]) -> zenoh.Session:
    r = cfg["router"]
    return zenoh.open(zenoh_config("router", [], r["listen"], r.get("config_file")))
