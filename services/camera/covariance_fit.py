"""The peak covariance of the deployed camera pipeline, fitted per frame class.

Why: an identification's 2×2 covariance is its eq. 3.3 spread (the combined score map's
Gaussian) times a σ scale per axis, plus a 0.5 px floor. The scales in the filter files were
fitted by ``train.calibrate`` on ~170 control faces per filter, before the dark bursts (ninth
round) and the verifier (tenth) changed which candidates are accepted and which box a face
keeps. This refits them on the pipeline that is deployed — filters, gate, bursts, verifier —
on scenes of their own, one scale per frame class the identifier decides separately
(``verifier.FRAME_CLASSES``), each axis's scale such that the mean normalised squared error is
exactly 1 on the calibration faces (``sigma_scale``), so that the mean NEES the evaluation
tests is 2 there.

Scenes (faces.py): pallet scenes 250000 + i drawn like the evaluation's (its mix of light), and
260000 + i drawn all dark so that a single dark frame (a moving vehicle's, never averaged) has
enough faces of its own — control-range seeds used by nothing else (never control-set or
evaluation seeds).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from services.camera import fitted_file
from services.camera.verifier import FRAME_CLASSES

COVARIANCE_SEED_BASE = 250_000  # evaluation-mix pallet scenes 250000 + i
COVARIANCE_DARK_BASE = 260_000  # pallet scenes drawn all dark: 260000 + i
MIN_FACES = 30  # a class with fewer matched faces keeps the filter file's scale
FORMAT = "forksight-camera-covariance/1"


def blocks(n_env: int, n_dark: int) -> list[tuple[str, int, int]]:
    """The calibration's scene blocks (faces.jobs): evaluation mix, then all dark."""
    return [("env", COVARIANCE_SEED_BASE, n_env), ("dark", COVARIANCE_DARK_BASE, n_dark)]



def sigma_scale(err: np.ndarray, std: np.ndarray, floor: float) -> np.ndarray:
    """Per-axis scale a with mean(e² / ((a σ)² + f²)) = 1 exactly (a root in a; the mean
    falls monotonically in a). ``calibrate``'s closed form a² = mean((e² − f²) / σ²) is this
    rule only without the floor, and reads ~2 % low with it (covariance_fit report)."""
    from scipy.optimize import brentq

    e, s = np.asarray(err, float).reshape(-1, 2), np.asarray(std, float).reshape(-1, 2)
    if not len(e):
        raise ValueError("no matched faces")
    s = np.maximum(s, 1e-6)
    out = np.empty(2)
    for k in range(2):
        def excess(a: float, k: int = k) -> float:
            return float(np.mean(e[:, k] ** 2 / ((a * s[:, k]) ** 2 + floor**2))) - 1.0

        lo, hi = 1e-4, 1.0
        while excess(hi) > 0 and hi < 1e4:
            hi *= 4.0
        out[k] = lo if excess(lo) <= 0 else brentq(excess, lo, hi, xtol=1e-9)
    return out


def fit(rows: list[dict[str, Any]], floor: float = 0.5, min_faces: int = MIN_FACES
        ) -> dict[str, Any]:
    """One σ scale per frame class with ≥ ``min_faces`` matched faces (the others are left
    out: the identifier keeps the filter file's scale for them)."""
    classes: dict[str, Any] = {}
    for c in FRAME_CLASSES:
        rs = [r for r in rows if r["cls"] == c]
        if len(rs) < min_faces:
            continue
        a = sigma_scale([r["err"] for r in rs], [r["std"] for r in rs], floor)
        classes[c] = {"scale": [float(a[0]), float(a[1])], "faces": len(rs)}
    return {"format": FORMAT, "floor_px": float(floor), "classes": classes}


def nees_of(rows: list[dict[str, Any]], model: dict[str, Any],
            fallback: Callable[[str], tuple[float, float]]) -> np.ndarray:
    """NEES of every row under ``model`` (``fallback``: the scale of a class it leaves out)."""
    if not rows:
        return np.zeros(0)
    f = float(model["floor_px"])
    a = np.array([model["classes"].get(r["cls"], {}).get("scale") or fallback(r["cls"])
                  for r in rows], float)
    e = np.array([r["err"] for r in rows], float)
    s = np.array([r["std"] for r in rows], float)
    return np.sum(e**2 / ((a * s) ** 2 + f * f), axis=1)


def no_fit(floor: float) -> dict[str, Any]:
    """A covariance model that fits no class: every class on its filter file's scale."""
    return {"format": FORMAT, "floor_px": float(floor), "classes": {}}


def file_scales(idf: Any) -> Callable[[str], tuple[float, float]]:
    """The σ scale each frame class takes from the filter files (no covariance file): the
    main filter's per light and burst, the backlight filter's own."""
    def scale(cls: str) -> tuple[float, float]:
        if cls == "backlight" and "backlight" in idf.specialists:
            return idf.specialists["backlight"].cov_scale_for(False, 1)
        return idf.cov_scale_for(cls != "normal", 3 if cls == "low_light_burst" else 1)

    return scale


def save(model: dict[str, Any], path: str | Path) -> None:
    fitted_file.write(model, path)


def load(path: str | Path) -> dict[str, Any]:
    """A covariance file, checked: its format, known classes, positive scales."""
    with fitted_file.read(path, FORMAT, "covariance") as m:
        floor = float(m["floor_px"])
        for c, v in m["classes"].items():
            if c not in FRAME_CLASSES:
                raise ValueError(f"unknown frame class {c!r}")
            a = [float(x) for x in v["scale"]]
            if len(a) != 2 or min(a) <= 0:
                raise ValueError(f"{c}: scale must be two positive numbers")
        if floor < 0:
            raise ValueError("floor_px < 0")
    return m
