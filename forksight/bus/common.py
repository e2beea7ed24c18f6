"""Small helpers the service loops share: calibration, publishing models, late imports."""

from __future__ import annotations

import importlib
from typing import Any

from pydantic import BaseModel

from forksight.bus import codec


class MissingAlgorithm(RuntimeError):
    """An algorithm module a service wraps is not installed/written yet."""


def need(module: str, attr: str) -> Any:
    """Import ``module.attr`` or fail with one clear line (no fake fallback)."""
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        raise MissingAlgorithm(
            f"{module} is not available ({exc}); this service cannot run"
        ) from exc
    try:
        return getattr(mod, attr)
    except AttributeError as exc:
        raise MissingAlgorithm(f"{module}.{attr} does not exist; this service cannot run") from exc


def calibration(cfg: dict[str, Any]):
    from calibration.file import default_calibration, load_calibration

    path = cfg.get("calibration")
    return load_calibration(path) if path else default_calibration(cfg["agv"])


def put_model(pub, m: BaseModel) -> None:
    data, enc = codec.encode_model(m)
    pub.put(data, encoding=enc)


def with_agv(items: list[BaseModel], agv: str) -> list[Any]:
    return [
        i.model_copy(update={"agv": agv}) if getattr(i, "agv", agv) != agv else i for i in items
    ]
