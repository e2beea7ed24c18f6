"""Pre-fusion correction of the camera peak (thesis §5.3.1, eq. 5.10).

The HOG peak is the best response to the model, not a geometric point of the pallet, so
it sits at a model-dependent offset from the point the laser identification projects to.
Eq. 5.10 shifts it by fractions of the bounding box: C = [k_w·W + C_x, k_h·H + C_y].
The fractions are fitted (least squares) from control images whose reference point is
known, and stored in the camera configuration (thesis: 5 % width, 12 % height).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class PeakCorrection:
    k_w: float = 0.0
    k_h: float = 0.0

    def apply(self, peak: tuple[float, float], bbox: tuple[float, float, float, float]
              ) -> tuple[float, float]:
        """Eq. 5.10: C_optim = [k_w·Width_BBox + C_x, k_h·Height_BBox + C_y]."""
        w = bbox[2] - bbox[0]
        h = bbox[3] - bbox[1]
        return peak[0] + self.k_w * w, peak[1] + self.k_h * h  # eq. 5.10

    def to_dict(self) -> dict[str, float]:
        return {"k_w": float(self.k_w), "k_h": float(self.k_h)}


def fit_correction(peaks: np.ndarray, bboxes: np.ndarray, targets: np.ndarray) -> PeakCorrection:
    """Least-squares k_w, k_h minimising Σ‖C_optim − target‖² over control detections.

    peaks (N, 2), bboxes (N, 4) as (u0, v0, u1, v1), targets (N, 2) the reference pixels
    (e.g. the projected laser point / true face centre). The two shifts are independent
    (no rotation, as in the thesis), so each is a 1-parameter regression through 0.
    """
    peaks = np.asarray(peaks, dtype=float).reshape(-1, 2)
    bboxes = np.asarray(bboxes, dtype=float).reshape(-1, 4)
    targets = np.asarray(targets, dtype=float).reshape(-1, 2)
    if peaks.shape[0] == 0:
        raise ValueError("fit_correction needs at least one control detection")
    w = bboxes[:, 2] - bboxes[:, 0]
    h = bboxes[:, 3] - bboxes[:, 1]
    du = targets[:, 0] - peaks[:, 0]
    dv = targets[:, 1] - peaks[:, 1]
    k_w = float(np.dot(w, du) / max(float(np.dot(w, w)), 1e-12))
    k_h = float(np.dot(h, dv) / max(float(np.dot(h, h)), 1e-12))
    return PeakCorrection(k_w, k_h)
