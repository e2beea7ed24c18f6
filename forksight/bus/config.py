"""Service configuration: one YAML file per deployment (``deploy/agv.yaml``), read the same
way by every service, with the AGV id and endpoints overridable from the command line/env.

Why explicit endpoints: multicast scouting is off everywhere (containers, CI, loopback tests
on free ports would otherwise find each other's routers)."""

from __future__ import annotations

import copy
import os
from pathlib import Path
from typing import Any

import yaml

from forksight.errors import InputError

DEFAULTS: dict[str, Any] = {
    "site": "demo",
    "agv": "agv1",
    "zenoh": {
        "mode": "client",
        "connect": ["tcp/127.0.0.1:7447"],
        "listen": [],
        "config_file": None,  # optional JSON5 base config (deploy/zenoh/client.json5)
    },
    "router": {"listen": ["tcp/127.0.0.1:7447"], "config_file": None},
    "calibration": None,  # path; None → calibration.file.default_calibration(agv)
    "laser": {"profile": "epal", "scans": 1, "window_s": 1.0, "config": {}},
    # yaml: camera YAML with the pallet_detector settings (None = the packaged
    # services/camera/camera.yaml); model: override its model file
    "camera": {"model": None, "yaml": None, "window_s": 1.6},  # window_s: burst span
    "fusion": {"max_camera_age_s": 0.5, "config": {}},
    "safety": {
        "stale_s": 1.5,  # identifications older than this cannot support a PICK
        "require": ["laser", "fusion"],  # services whose liveliness a decision needs
        "config": {},
    },
    "gateway": {
        "host": "127.0.0.1",
        "port": 8000,
        "db": "var/forksight.db",
        "pick_timeout_s": 1.0,
        "batch_max": 1000,
        "synchronous": "FULL",  # FULL: a committed decision survives power loss (WAL fsync)
        "zones": {},  # name: [x0, y0, x1, y1] in world coordinates
        "pallet_max_age_s": 600.0,
    },
    "sim": {
        "seed": 1,
        "laser_model": "sick_s3000",
        "laser_hz": 5.0,
        "camera_hz": 1.0,
        "odom_hz": 10.0,
        "speed": 1.0,  # m/s while driving between pick stations
        "scenario": None,
        "mission": True,
        "gateway_url": "http://127.0.0.1:8000",
        "settle_s": 1.2,  # stand still this long before asking (thesis: vehicle stopped)
        "camera": True,
        "start_pose": None,  # [x, y, θ] world; None = a station in front of a pallet
    },
}


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def load_config(
    path: str | Path | None = None, agv: str | None = None, connect: str | None = None
) -> dict[str, Any]:
    """Defaults ∘ file ∘ env (FORKSIGHT_CONNECT, FORKSIGHT_AGV, FORKSIGHT_SITE) ∘ arguments."""
    cfg = copy.deepcopy(DEFAULTS)
    if path is not None:
        p = Path(path)
        try:
            data = yaml.safe_load(p.read_text()) or {}
        except OSError as exc:
            raise InputError(f"{p}: cannot read config ({exc.strerror})") from exc
        except yaml.YAMLError as exc:
            raise InputError(f"{p}: invalid YAML ({exc})") from exc
        if not isinstance(data, dict):
            raise InputError(f"{p}: config must be a mapping")
        unknown = set(data) - set(DEFAULTS)
        if unknown:
            raise InputError(f"{p}: unknown config section(s) {sorted(unknown)}")
        cfg = _merge(cfg, data)
    env_connect = os.environ.get("FORKSIGHT_CONNECT")
    if env_connect:
        cfg["zenoh"]["connect"] = [e for e in env_connect.split(",") if e]
    if os.environ.get("FORKSIGHT_GATEWAY_URL"):
        cfg["sim"]["gateway_url"] = os.environ["FORKSIGHT_GATEWAY_URL"]
    if os.environ.get("FORKSIGHT_SITE"):
        cfg["site"] = os.environ["FORKSIGHT_SITE"]
    if os.environ.get("FORKSIGHT_AGV"):
        cfg["agv"] = os.environ["FORKSIGHT_AGV"]
    if agv:
        cfg["agv"] = agv
    if connect:
        cfg["zenoh"]["connect"] = [e for e in connect.split(",") if e]
    for e in cfg["zenoh"]["connect"] + cfg["zenoh"]["listen"] + cfg["router"]["listen"]:
        if not isinstance(e, str) or "/" not in e:
            raise InputError(f"config: endpoint {e!r} must look like tcp/HOST:PORT")
    return cfg
