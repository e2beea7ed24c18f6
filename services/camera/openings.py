"""Fork-pocket openings: a pallet face is blocks with two see-through openings between them.

Why: the root filter and the verifier score HOG, which is contrast-normalised per block, so
the bottom layer of a plank stack — a solid sleeper under spacer battens, the right width,
height and edges at the right rows — scores like a pallet face (seed 1430800, twelfth round).
What the sleeper lacks is the thing the forks need: the two pockets. Seen head-on, the band
of a pallet face below its cross boards (EPAL: 0–100 mm of 144 mm, pockets 228 mm of 800 mm
on each side of the centre block) alternates wood and opening, and an opening shows what is
under and behind the pallet — shadow in most light, the bright door behind it when backlit —
so the band's column profile has a strong contrast either way. A solid face has none.

Statistic: the column profile of the box's pocket band (rows ``band`` of the box height
measured from its bottom edge, the inner ``inner`` of its width, averaged over rows and
resampled to ``columns`` bins), and its Michelson contrast between two quantiles,
(q_hi − q_lo) / (q_hi + q_lo + 1): gain-invariant, so lit, dark and backlit frames share one
limit, fitted on calibration faces only (``fit``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.stats import norm

from services.camera import fitted_file
from services.camera.verifier import FRAME_CLASSES

# rows 15–55 % of the box from its bottom: inside the pockets (0–69 %) with room for a box
# that is ±10 % off the face; columns: the inner 90 % of the box
BAND = (0.15, 0.55)
INNER = 0.9
COLUMNS = 32
QUANTILES = (0.15, 0.85)


def band_profile(gray: np.ndarray, bbox: tuple[float, float, float, float],
                 band: tuple[float, float] = BAND, inner: float = INNER,
                 columns: int = COLUMNS) -> np.ndarray | None:
    """Mean grey level of each of ``columns`` bins across the box's pocket band (None when
    the band has fewer than 2 × 4 pixels inside the image)."""
    u0, v0, u1, v1 = (float(v) for v in bbox)
    h, w = v1 - v0, u1 - u0
    ra, rb = v1 - band[1] * h, v1 - band[0] * h
    ca, cb = u0 + 0.5 * (1 - inner) * w, u1 - 0.5 * (1 - inner) * w
    r0, r1 = max(int(round(ra)), 0), min(int(round(rb)), gray.shape[0])
    c0, c1 = max(int(round(ca)), 0), min(int(round(cb)), gray.shape[1])
    if r1 - r0 < 2 or c1 - c0 < 4:
        return None
    crop = np.ascontiguousarray(gray[r0:r1, c0:c1], np.float32)
    rows = crop.mean(axis=0, keepdims=True)
    return cv2.resize(rows, (columns, 1), interpolation=cv2.INTER_AREA)[0]


def contrast(profile: np.ndarray | None, quantiles: tuple[float, float] = QUANTILES) -> float:
    """Michelson contrast of a profile between two quantiles (nan without a profile)."""
    if profile is None:
        return float("nan")
    lo, hi = np.quantile(profile, quantiles)
    return float((hi - lo) / (hi + lo + 1.0))


def opening_contrast(gray: np.ndarray, bbox: tuple[float, float, float, float]) -> float:
    """The pocket band's contrast of one box (module docstring)."""
    return contrast(band_profile(gray, bbox))


FORMAT = "forksight-camera-openings/1"
P_REJECT = 1e-4  # the share of a class's pallet faces the fitted limit may reject
MIN_FACES = 50  # a class with fewer calibration faces takes the lowest fitted limit


@dataclass(frozen=True)
class OpeningsCheck:
    """Minimum pocket-band contrast per frame class (verifier.FRAME_CLASSES)."""

    limits: dict[str, float]
    band: tuple[float, float] = BAND
    inner: float = INNER
    columns: int = COLUMNS
    quantiles: tuple[float, float] = QUANTILES

    def value(self, gray: np.ndarray, bbox: tuple[float, float, float, float]) -> float:
        return contrast(band_profile(gray, bbox, self.band, self.inner, self.columns),
                        self.quantiles)

    def limit(self, cls: str) -> float:
        return self.limits.get(cls, min(self.limits.values()))

    def reason(self, value: float, cls: str) -> str | None:
        """None when the band shows openings, else the rejection reason (no band inside
        the image is no evidence of openings: rejected)."""
        lim = self.limit(cls)
        if np.isfinite(value) and value >= lim:
            return None
        shown = "no band in the image" if not np.isfinite(value) else f"contrast {value:.3f}"
        return f"no fork pockets: {shown} < {lim:.3f} ({cls})"

    def to_dict(self) -> dict[str, Any]:
        return {"format": FORMAT, "limits": {k: float(v) for k, v in self.limits.items()},
                "band": list(self.band), "inner": self.inner, "columns": self.columns,
                "quantiles": list(self.quantiles)}


def fit(values: np.ndarray, classes: np.ndarray, p_reject: float = P_REJECT,
        margin: float = 0.1, min_faces: int = MIN_FACES
        ) -> tuple[OpeningsCheck, dict[str, Any]]:
    """Per-class limits from calibration faces' contrasts, fitted on pallets only: a
    log-normal tail from the median and MAD of log contrast, at ``p_reject``, and never above
    (1 − ``margin``) × the class's lowest face (the fitted tail is a model; the faces are
    data). Classes with fewer than ``min_faces`` faces get the lowest fitted limit."""
    v, c = np.asarray(values, float), np.asarray(classes)
    if not np.isfinite(v).all():
        raise ValueError(f"openings: {int((~np.isfinite(v)).sum())} faces without a band")
    limits: dict[str, float] = {}
    stats: dict[str, Any] = {"p_reject": p_reject, "margin": margin, "classes": {}}
    for k in FRAME_CLASSES:
        x = np.log(np.maximum(v[c == k], 1e-6))
        if x.size < min_faces:
            continue
        mu, s = float(np.median(x)), float(1.4826 * np.median(np.abs(x - np.median(x))))
        tail = float(np.exp(mu + norm.ppf(p_reject) * s))
        limits[k] = min(tail, (1 - margin) * float(np.exp(x.min())))
        stats["classes"][k] = {"faces": int(x.size), "median": float(np.exp(mu)),
                               "log_mad_sigma": s, "lognormal_limit": tail,
                               "lowest": float(np.exp(x.min())), "limit": limits[k]}
    if not limits:
        raise ValueError(f"openings: no frame class has ≥ {min_faces} faces")
    chk = OpeningsCheck(limits)
    ok = v >= np.array([chk.limit(k) for k in c])
    stats["rejected_faces"] = int((~ok).sum())
    stats["faces"] = int(v.size)
    return chk, stats


def save(chk: OpeningsCheck, path: str | Path, extra: dict[str, Any] | None = None) -> None:
    fitted_file.write({**chk.to_dict(), **(extra or {})}, path)


def load(path: str | Path) -> OpeningsCheck:
    """An openings file, checked: its format, limits in [0, 1) for known frame classes, a
    band inside the box."""
    with fitted_file.read(path, FORMAT, "openings") as m:
        lim = {str(k): float(v) for k, v in m["limits"].items()}
        band = (float(m["band"][0]), float(m["band"][1]))
        q = (float(m["quantiles"][0]), float(m["quantiles"][1]))
        chk = OpeningsCheck(lim, band, float(m["inner"]), int(m["columns"]), q)
        if not lim or set(lim) - set(FRAME_CLASSES) or not all(0 <= x < 1 for x in lim.values()):
            raise ValueError(f"limits must be in [0, 1) for classes of {FRAME_CLASSES}")
        if not (0 <= band[0] < band[1] <= 1 and 0 < chk.inner <= 1 and chk.columns >= 4
                and 0 <= q[0] < q[1] <= 1):
            raise ValueError("band 0 ≤ a < b ≤ 1, inner in (0, 1], columns ≥ 4, quantiles "
                             "0 ≤ lo < hi ≤ 1 needed")
    return chk
