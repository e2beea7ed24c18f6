"""Appearance offset regressors per frame class, fitted on the deployed pipeline.

Why: the offset regressor (offset.py) halves the horizontal peak error under yaw, but each
filter file carries one fitted on a few hundred control windows (556 for the main filter,
lit and dark frames together; 376 for the backlight filter). Dark and backlit windows are
noisier pictures of the same geometry, and their peaks miss by 10–15 px (2–3 % of the box)
several times as often as lit ones (covariance_fit's 3,800 calibration faces: 6.7 % of single
dark, 2.3 % of dark-burst, 4.2 % of backlit faces against 0.1 % of lit ones). So each frame
class (verifier.FRAME_CLASSES) gets a regressor of its own, fitted with offset.py's ridge on
thousands of the deployed detector's own accepted windows (faces.py), drawn in the training
seed range (140000+: never control or evaluation scenes).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from forksight.errors import InputError
from services.camera.offset import (
    DESCRIPTORS,
    OffsetRegressor,
    fit_offset_regressor,
    peak_shift,
)
from services.camera.verifier import FRAME_CLASSES

OFFSET_SEED_BASES = {"env": 140_000, "dark": 144_000, "backlit": 146_000}  # training range
GROUPINGS = {"pooled": dict.fromkeys(FRAME_CLASSES, "all"),
             "light": {"normal": "lit", "low_light": "dark", "low_light_burst": "dark",
                       "backlight": "backlit"},
             "class": {c: c for c in FRAME_CLASSES}}
MAX_TARGET_PX = 40.0  # a match further off is a gross mismatch, not an offset (train.py)


def targets(rows: list[dict[str, Any]]
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Windows, target fractions (true centre u − raw peak u) / box width, the peaks'
    shifts from their box centres, and the keep mask (``MAX_TARGET_PX``) of window rows
    (faces.collect(..., windows=True))."""
    if not rows:
        return (np.zeros((0, 0, 0, 31), np.float32), np.zeros(0), np.zeros(0),
                np.zeros(0, bool))
    W = np.stack([np.asarray(r["window"], np.float32) for r in rows])
    du = np.array([r["center_u"] - r["raw_u"] for r in rows])
    w = np.array([r["size"][0] for r in rows])
    sh = np.array([peak_shift(r["raw_u"], r["bbox"]) for r in rows])
    return W, du / w, sh, np.abs(du) <= MAX_TARGET_PX


def fit(rows: list[dict[str, Any]], groups: dict[str, str], seed: int = 0,
        min_windows: int = 50, kind: str = "window", use_shift: bool = True
        ) -> dict[str, OffsetRegressor]:
    """One regressor per group of frame classes (``groups``: class → group name) with at
    least ``min_windows`` windows, on the ``kind`` descriptor and (``use_shift``) the
    peak's shift from its box centre; returned per frame class."""
    cls = np.array([r["cls"] for r in rows])
    W, frac, sh, keep = targets(rows)
    out: dict[str, OffsetRegressor] = {}
    for g in sorted(set(groups.values())):
        members = [c for c in FRAME_CLASSES if groups.get(c) == g]
        k = keep & np.isin(cls, members)
        if k.sum() < min_windows:
            continue
        reg = fit_offset_regressor(W[k], frac[k], seed=seed, kind=kind,
                                   shift=sh[k] if use_shift else None)
        out.update(dict.fromkeys(members, reg))
    return out


def residual_px(rows: list[dict[str, Any]], regs: dict[str, OffsetRegressor],
                fallback: Any) -> np.ndarray:
    """Horizontal error (px) of each row's peak with ``regs`` (``fallback(cls)``: the
    regressor of a class ``regs`` leaves out): the raw peak plus the predicted offset, minus
    the true centre (eq. 5.10's constant fraction left out: < 0.3 % of the box)."""
    if not rows:
        return np.zeros(0)
    W, _, sh, _ = targets(rows)
    e = np.empty(len(rows))
    for i, r in enumerate(rows):
        reg = regs.get(r["cls"]) or fallback(r["cls"])
        du = reg.predict(W[i], sh[i]) * r["size"][0] if reg is not None else 0.0
        e[i] = r["raw_u"] + du - r["center_u"]
    return e


def file_offsets(idf: Any) -> Callable[[str], OffsetRegressor | None]:
    """The regressor each frame class takes from the filter files (no offset file)."""
    def reg(cls: str) -> OffsetRegressor | None:
        if cls == "backlight" and "backlight" in idf.specialists:
            return idf.specialists["backlight"].offset_regressor
        return idf.offset_regressor

    return reg


def error_table(rows: list[dict[str, Any]], regs: dict[str, OffsetRegressor],
                fallback: Callable[[str], OffsetRegressor | None]) -> dict[str, Any]:
    """Per frame class: faces, RMS horizontal error and the share beyond 9 px."""
    e = residual_px(rows, regs, fallback)
    cls = np.array([r["cls"] for r in rows])
    return {c: {"faces": int(m.sum()), "rms_px": float(np.sqrt(np.mean(e[m] ** 2))),
                "over_9px": float(np.mean(np.abs(e[m]) > 9.0))}
            for c in FRAME_CLASSES for m in [cls == c] if m.any()}


def save(regs: dict[str, OffsetRegressor], meta: dict[str, Any], path: str | Path) -> None:
    """Per frame class: coef, intercept (+ fw, alpha); meta as JSON (with the descriptor)."""
    kinds = {r.kind for r in regs.values()}
    if len(kinds) > 1:
        raise ValueError(f"one descriptor per offset file, got {sorted(kinds)}")
    meta = {**meta, "descriptor": kinds.pop() if kinds else "columns"}
    arrays = {f"{c}__coef": r.coef for c, r in regs.items()}
    arrays.update({f"{c}__params": np.array([r.intercept, r.fw, r.alpha, np.nan if
                                             r.shift_coef is None else r.shift_coef])
                   for c, r in regs.items()})
    np.savez(path, meta=np.array(json.dumps(meta)), **arrays)


def load(path: str | Path) -> tuple[dict[str, OffsetRegressor], dict[str, Any]]:
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such camera offset file")
    try:
        with np.load(p, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            regs = {}
            kind = str(meta.get("descriptor", "columns"))
            if kind not in DESCRIPTORS:
                raise ValueError(f"descriptor {kind!r}")
            for c in FRAME_CLASSES:
                if f"{c}__coef" in z.files:
                    b, fw, alpha, sc = (float(v) for v in z[f"{c}__params"])
                    coef = z[f"{c}__coef"].astype(np.float64)
                    col = int(fw) * 31  # one column's values; a window has fh columns' worth
                    if coef.ndim != 1 or not coef.size or coef.size % col or (
                            kind == "columns" and coef.size != col):
                        raise ValueError(f"{c}: {coef.shape} coefficients for fw {fw:g}")
                    regs[c] = OffsetRegressor(coef, b, int(fw), alpha, kind,
                                              None if np.isnan(sc) else sc)
    except (OSError, KeyError, ValueError) as exc:
        raise InputError(f"{p}: not a camera offset file ({exc})") from exc
    return regs, meta
