"""Thesis post-processing of the HOG score pyramid (§3.2.3.1, eq. 3.1–3.3).

Every level's score map is brought to image coordinates (the "resize to image size"
step, done with the exact cell→pixel mapping so the levels align), cut to the bounding
box of one detection (so that several pallets do not cancel, Fig. 3.27–3.28), shifted and
normalised to a pseudo-probability (eq. 3.1), multiplied starting from the uniform
confusion map (eq. 3.2) and modelled as a 2D Gaussian from its max-projections (eq. 3.3).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from forksight.uncertainty import chi2_k2


@dataclass
class Detection:
    """One window above threshold: bbox in image pixels (u0, v0, u1, v1), its score, the
    pyramid level it came from and the level scale."""

    bbox: tuple[float, float, float, float]
    score: float
    level: int
    scale: float
    cell: tuple[int, int] = (0, 0)  # window top-left (row, col) in the level's feature cells


@dataclass
class MapGaussian:
    """Eq. 3.3 result in image pixels; ``n_levels`` maps were multiplied."""

    peak: tuple[float, float]
    std: tuple[float, float]
    n_levels: int


def normalise_map(m: np.ndarray) -> np.ndarray:
    """Eq. 3.1: M_L0 = M_L − min(M_L); M_LN = M_L0 / Σ M_L0 (uniform if the map is flat)."""
    # In place on the one float64 copy (no further full-size temporaries; same values).
    m0 = m.astype(np.float64)
    m0 -= float(np.min(m))  # eq. 3.1
    s = float(m0.sum())
    if not np.isfinite(s) or s <= 0.0:
        return np.full(m.shape, 1.0 / m.size)
    m0 /= s  # eq. 3.1
    return m0


def fuse_maps(maps: list[np.ndarray]) -> np.ndarray | None:
    """Eq. 3.2: M_R starts as the confusion map 1/num(bins); M_R ← M_R·M_LN / Σ(M_R·M_LN)
    for every normalised level map. None when the product vanishes (no common support)."""
    if not maps:
        return None
    mr = np.full(maps[0].shape, 1.0 / maps[0].size)  # confusion map
    for m in maps:
        prod = normalise_map(m)  # a fresh array: the product is formed in place
        prod *= mr  # eq. 3.2 (M_LN·M_R = M_R·M_LN exactly)
        s = float(prod.sum())
        if not np.isfinite(s) or s <= 0.0:
            return None
        prod /= s  # eq. 3.2
        mr = prod
    return mr


def profile_gaussian(v: np.ndarray) -> tuple[float, float]:
    """Eq. 3.3 on one max-projection vector V: 1-based peak and standard deviation,
    V_peak = Σ (idx+1)·(V−min V)/(ΣV − numel·min V), V_std likewise."""
    v = np.asarray(v, dtype=np.float64)
    vmin = float(v.min())
    den = float(v.sum()) - v.size * vmin  # eq. 3.3 denominator
    idx1 = np.arange(1, v.size + 1, dtype=np.float64)
    if den <= 0.0:
        w = np.full(v.size, 1.0 / v.size)
    else:
        w = (v - vmin) / den
    peak = float(np.sum(idx1 * w))  # eq. 3.3
    std = float(np.sqrt(np.sum((idx1 - peak) ** 2 * w)))  # eq. 3.3
    return peak, std


def map_gaussian(m: np.ndarray, origin: tuple[float, float] = (0.0, 0.0),
                 step: float = 1.0) -> tuple[tuple[float, float], tuple[float, float]]:
    """Peak (u, v) and (σu, σv) of a combined map from its row/column max-projections
    (Fig. 3.30), converted to image pixels: sample k (0-based) sits at origin + k·step."""
    cols = m.max(axis=0)  # max along each column → horizontal profile
    rows = m.max(axis=1)  # max along each row → vertical profile
    pu, su = profile_gaussian(cols)
    pv, sv = profile_gaussian(rows)
    return ((origin[0] + (pu - 1.0) * step, origin[1] + (pv - 1.0) * step),
            (su * step, sv * step))


def level_submap(
    score: np.ndarray, scale: float, cell: int, object_center_cells: tuple[float, float],
    us: np.ndarray, vs: np.ndarray, pad: tuple[int, int] = (0, 0),
) -> np.ndarray:
    """A level's score map resampled (bilinear) at image pixels us × vs.

    The score at level cell (y, x) belongs to the window whose object centre is at level
    pixel ((x + 1 + ocx)·cell, (y + 1 + ocy)·cell) (one border cell is consumed by the
    HOG normalisation), i.e. image pixel that / scale − ½ (pixel centres at integers).
    ``pad`` = (rows, cols) of zero-feature padding in front of the level's feature map.
    """
    ocy, ocx = object_center_cells
    mx = ((us + 0.5) * scale / cell - 1.0 - ocx + pad[1]).astype(np.float32)
    my = ((vs + 0.5) * scale / cell - 1.0 - ocy + pad[0]).astype(np.float32)
    mapx = np.broadcast_to(mx[None, :], (vs.size, us.size)).copy()
    mapy = np.broadcast_to(my[:, None], (vs.size, us.size)).copy()
    return cv2.remap(np.ascontiguousarray(score, dtype=np.float32), mapx, mapy,
                     cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def nms(dets: list[Detection], overlap: float = 0.5) -> list[Detection]:
    """Greedy NMS (Felzenszwalb): by decreasing score, skip a box that is at least
    ``overlap`` covered by an already selected box."""
    if not dets:
        return []
    boxes = np.array([d.bbox for d in dets], dtype=np.float64)
    order = np.argsort([-d.score for d in dets], kind="stable")
    area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    keep: list[int] = []
    for i in order:
        if keep:
            k = boxes[keep]
            iw = np.minimum(k[:, 2], boxes[i, 2]) - np.maximum(k[:, 0], boxes[i, 0])
            ih = np.minimum(k[:, 3], boxes[i, 3]) - np.maximum(k[:, 1], boxes[i, 1])
            iw, ih = np.maximum(iw, 0.0), np.maximum(ih, 0.0)
            if np.any(iw * ih >= overlap * area[i]):
                continue
        keep.append(int(i))
    return [dets[i] for i in keep]


def overlaps_min(box: tuple[float, float, float, float], boxes: list, overlap: float) -> bool:
    """True when ``box`` and one of ``boxes`` intersect by ≥ ``overlap`` of the SMALLER of the
    two: a box inside (or around) another one. NMS's cover rule is one-sided (a large box
    around a smaller, better one survives it); with a low proposal score that is how a
    second box around the same face reaches the verifier."""
    if not boxes:
        return False
    k = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    iw = np.maximum(np.minimum(k[:, 2], box[2]) - np.maximum(k[:, 0], box[0]), 0.0)
    ih = np.maximum(np.minimum(k[:, 3], box[3]) - np.maximum(k[:, 1], box[1]), 0.0)
    a = (box[2] - box[0]) * (box[3] - box[1])
    ak = (k[:, 2] - k[:, 0]) * (k[:, 3] - k[:, 1])
    return bool(np.any(iw * ih >= overlap * np.minimum(a, ak)))


def ellipse_extent(std: tuple[float, float], p: float) -> tuple[float, float]:
    """Full width/height of the p-probability ellipse of a diagonal covariance."""
    k = float(np.sqrt(chi2_k2(p, 2)))
    return 2.0 * k * std[0], 2.0 * k * std[1]


def check_detection(
    bbox: tuple[float, float, float, float], peak: tuple[float, float],
    std: tuple[float, float], max_shift: float = 0.2, max_ellipse: float = 0.5,
    ellipse_p: float = 0.95,
) -> str | None:
    """Thesis false-positive test: None when valid, else the reason for rejection.
    Valid when the peak is within ``max_shift`` of the box size from the box centre and
    the ``ellipse_p`` ellipse is smaller than ``max_ellipse`` of the box size."""
    u0, v0, u1, v1 = bbox
    w, h = u1 - u0, v1 - v0
    du = abs(peak[0] - 0.5 * (u0 + u1))
    dv = abs(peak[1] - 0.5 * (v0 + v1))
    if du > max_shift * w or dv > max_shift * h:
        return (f"peak displaced {du / w:.0%} of width, {dv / h:.0%} of height "
                f"(limit {max_shift:.0%})")
    ew, eh = ellipse_extent(std, ellipse_p)
    if ew > max_ellipse * w or eh > max_ellipse * h:
        return (f"ellipse {ew / w:.0%} of width, {eh / h:.0%} of height "
                f"(limit {max_ellipse:.0%})")
    return None
