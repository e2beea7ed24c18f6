"""Laser ↔ camera association on the image (thesis §5.3, eq. 5.9–5.10).

Two distributions are compatible when the Mahalanobis distance with the summed covariances
is below a threshold (3 in the thesis). All laser × camera pairs are compared (brute force);
a distribution compatible with more than one other rejects every identification involved —
"better a missed identification than a wrong one".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def corrected_peak(peak: ArrayLike, bbox: ArrayLike, fractions: tuple[float, float]) -> Array:
    """Eq. 5.10 pre-fusion correction: shift the score peak by (k_w·W, k_h·H) of its box.

    bbox is (u0, v0, u1, v1) in pixels, as the camera identifier writes it; positive
    fractions shift right / down. Same formula as services.camera.correction.PeakCorrection.
    """
    p = np.asarray(peak, dtype=float).reshape(-1, 2)
    b = np.asarray(bbox, dtype=float).reshape(-1, 4)
    return p + (b[:, 2:4] - b[:, 0:2]) * np.asarray(fractions, dtype=float)


def mahalanobis_matrix(mu_l: ArrayLike, C_l: ArrayLike, mu_c: ArrayLike, C_c: ArrayLike
                       ) -> Array:
    """(L, C) matrix of eq. 5.9: √((μ_l − μ_c)ᵀ (C_l + C_c)⁻¹ (μ_l − μ_c))."""
    ml = np.asarray(mu_l, dtype=float).reshape(-1, 2)
    mc = np.asarray(mu_c, dtype=float).reshape(-1, 2)
    if ml.shape[0] == 0 or mc.shape[0] == 0:
        return np.zeros((ml.shape[0], mc.shape[0]))
    Cl = np.asarray(C_l, dtype=float).reshape(-1, 2, 2)
    Cc = np.asarray(C_c, dtype=float).reshape(-1, 2, 2)
    E = ml[:, None, :] - mc[None, :, :]  # (L, C, 2)
    S = Cl[:, None] + Cc[None, :]  # (L, C, 2, 2)
    sol = np.linalg.solve(S, E[..., None])[..., 0]
    return np.sqrt(np.maximum(np.einsum("lcd,lcd->lc", E, sol), 0.0))


@dataclass
class Association:
    """Outcome of the brute-force matching."""

    distance: Array  # (L, C) Mahalanobis distances
    compatible: Array  # (L, C) bool, distance < threshold
    match: Array  # (L,) camera index confirmed for each laser id, −1 if none
    ambiguous_laser: Array  # (L,) bool: rejected by the ambiguity rule
    ambiguous_camera: Array  # (C,) bool


def associate(distance: ArrayLike, threshold: float = 3.0,
              laser_mask: ArrayLike | None = None, camera_mask: ArrayLike | None = None,
              pair_mask: ArrayLike | None = None) -> Association:
    """Brute-force pairing with the thesis's ambiguity rule.

    ``laser_mask`` / ``camera_mask`` exclude identifications that may not take part (e.g. a
    laser pallet outside the image, or one refused by the time sync): excluded ones are
    compatible with nothing; ``pair_mask`` (L, C) vetoes individual pairs (extra gates).
    """
    D = np.asarray(distance, dtype=float)
    n_l, n_c = D.shape
    comp = D < threshold
    if laser_mask is not None:
        comp &= np.asarray(laser_mask, dtype=bool)[:, None]
    if camera_mask is not None:
        comp &= np.asarray(camera_mask, dtype=bool)[None, :]
    if pair_mask is not None:
        comp &= np.asarray(pair_mask, dtype=bool)
    multi_l = comp.sum(axis=1) > 1  # a laser compatible with > 1 camera
    multi_c = comp.sum(axis=0) > 1  # a camera compatible with > 1 laser
    # reject every identification involved with an ambiguous one (both directions)
    amb_l = multi_l | (comp & multi_c[None, :]).any(axis=1)
    amb_c = multi_c | (comp & multi_l[:, None]).any(axis=0)
    match = np.full(n_l, -1, dtype=int)
    ok = comp & ~amb_l[:, None] & ~amb_c[None, :]
    rows, cols = np.nonzero(ok)
    match[rows] = cols
    return Association(D, comp, match, amb_l, amb_c)
