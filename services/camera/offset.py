"""Appearance-based horizontal peak offset (issue 4: localisation at |yaw| ≥ 10°).

Eq. 5.10 shifts the peak by a constant fraction of the box. Under yaw the true face centre
(the projected 3-D centre) sits off the visible-face box centre — the near half of the face
looks wider — and the offset flips sign with the yaw, so a constant fraction cannot undo it
(≈ −1 px per degree on the simulated rig). The yaw shows in the detection window itself
(the visible side, the perspective of the blocks), so the fraction is predicted from the
window's HOG features: du = w · (β·φ(x) + β₀), a ridge regression (Felzenszwalb et al. 2010
use a linear bounding-box predictor in the same spirit). φ = per-column channel sums of the
window (31 × fw values): horizontal layout is what carries the yaw, the rows do not.

Training targets are true face-centre offsets on training/control images, never used at
inference; each window is also used mirrored (features mirrored, target negated), so the
predictor is exactly antisymmetric under a left–right flip and its mean offset is zero
for a frontal face.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from services.camera.hog import MIRROR_CHANNELS

DESCRIPTORS = ("columns", "window")


def descriptor(window: np.ndarray, kind: str = "columns") -> np.ndarray:
    """(…, fh, fw, 31) window(s) → φ: per-column channel sums (…, fw·31; the φ above), or
    the whole window (…, fh·fw·31: the rows too — the pallet's blocks and deck boards —
    which thousands of training windows can afford, offset_fit.py)."""
    w = np.asarray(window, dtype=np.float64)
    if kind == "window":
        return w.reshape(*w.shape[:-3], -1)
    return w.sum(axis=-3).reshape(*w.shape[:-3], -1)


def mirror_descriptor(phi: np.ndarray, fw: int) -> np.ndarray:
    """φ of the mirrored window: columns reversed and channels permuted (hog.mirror_features);
    for either kind (a whole-window φ is fh rows of fw columns)."""
    p = np.asarray(phi).reshape(*np.shape(phi)[:-1], -1, fw, 31)
    return p[..., ::-1, :][..., MIRROR_CHANNELS].reshape(np.shape(phi))


@dataclass
class OffsetRegressor:
    """du / box width = coef·φ + intercept (intercept 0 by the mirror symmetry)."""

    coef: np.ndarray
    intercept: float
    fw: int
    alpha: float = 0.0
    kind: str = "columns"  # descriptor()
    # weight of the peak's own shift from the box centre, (peak u − box centre u) / width
    # (None = not a feature): lets the fit blend the eq. 3.3 peak with the box centre
    shift_coef: float | None = None

    def predict(self, window: np.ndarray, shift: float = 0.0) -> float:
        """Predicted horizontal offset of the true face centre from the peak, in box widths
        (``shift``: the peak's shift from the box centre, box widths)."""
        v = float(descriptor(window, self.kind) @ self.coef + self.intercept)
        return v + (self.shift_coef * float(shift) if self.shift_coef is not None else 0.0)

    def to_dict(self) -> dict:
        return {"coef": [float(c) for c in self.coef], "intercept": float(self.intercept),
                "fw": int(self.fw), "alpha": float(self.alpha), "kind": self.kind,
                "shift_coef": self.shift_coef}

    @classmethod
    def from_dict(cls, d: dict) -> OffsetRegressor:
        sc = d.get("shift_coef")
        return cls(np.asarray(d["coef"], dtype=np.float64), float(d["intercept"]),
                   int(d["fw"]), float(d.get("alpha", 0.0)), str(d.get("kind", "columns")),
                   None if sc is None else float(sc))


def peak_shift(raw_u: float, bbox: Any) -> float:
    """The eq. 3.3 peak's shift from its box centre, in box widths (a regressor feature)."""
    return (float(raw_u) - 0.5 * (bbox[0] + bbox[2])) / max(float(bbox[2] - bbox[0]), 1e-9)


def _ridge_path(X: np.ndarray, y: np.ndarray, alphas: tuple[float, ...],
                free: np.ndarray | None = None
                ) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """(coef, free coef, intercept) of ridge regression for every α from one SVD: the
    intercept and the ``free`` columns (N, k) are not penalised. By Frisch–Waugh–Lovell the
    penalised part is the ridge of X and y with the free columns projected out,
    coef = V diag(s / (s² + α)) Uᵀ ỹ, and the free part the least squares of what is left."""
    xm, ym = X.mean(axis=0), float(y.mean())
    Xc, yc = X - xm, y - ym
    F = np.zeros((len(X), 0)) if free is None else np.asarray(free, float).reshape(len(X), -1)
    fm = F.mean(axis=0)
    Fc = F - fm
    Fc[:, np.linalg.norm(Fc, axis=0) < 1e-9 * np.sqrt(len(X))] = 0.0  # constant: no feature
    if F.shape[1]:
        pinv = np.linalg.pinv(Fc)  # a zeroed (constant) column gets weight 0
        Xc, yc = Xc - Fc @ (pinv @ Xc), yc - Fc @ (pinv @ yc)
    u, sv, vt = np.linalg.svd(Xc, full_matrices=False)
    uty = u.T @ yc
    out = []
    for a in alphas:
        coef = vt.T @ (sv / (sv**2 + a) * uty)
        g = pinv @ (y - ym - (X - xm) @ coef) if F.shape[1] else np.zeros(0)
        out.append((coef, g, ym - float(xm @ coef) - float(fm @ g)))
    return out


def fit_offset_regressor(windows: np.ndarray, frac: np.ndarray,
                         alphas: tuple[float, ...] = (0.1, 0.3, 1, 3, 10, 30, 100, 300),
                         seed: int = 0, kind: str = "columns",
                         shift: np.ndarray | None = None) -> OffsetRegressor:
    """Ridge fit of frac = (true centre u − peak u) / box width on the windows (N, fh, fw, 31),
    mirror-augmented; the ridge strength is chosen by 5-fold CV (a window and its mirror
    stay in the same fold). ``shift`` (N,): the peak's shift from its box centre in box
    widths, an unpenalised feature (negated in the mirror)."""
    windows = np.asarray(windows, dtype=np.float64)
    frac = np.asarray(frac, dtype=np.float64).ravel()
    if len(windows) < 10:
        raise ValueError(f"offset regressor needs ≥ 10 windows, got {len(windows)}")
    if kind not in DESCRIPTORS:
        raise ValueError(f"offset descriptor {kind!r}: one of {', '.join(DESCRIPTORS)}")
    fw = windows.shape[2]
    phi = descriptor(windows, kind)
    X = np.vstack([phi, mirror_descriptor(phi, fw)])
    y = np.r_[frac, -frac]
    F = None
    if shift is not None:
        sh = np.asarray(shift, dtype=np.float64).ravel()
        F = np.r_[sh, -sh][:, None]
    fold_of = np.empty(len(phi), np.int64)
    fold_of[np.random.default_rng(seed).permutation(len(phi))] = np.arange(len(phi)) % 5
    folds = np.r_[fold_of, fold_of]
    sse = np.zeros(len(alphas))
    for k in range(5):
        tr, te = folds != k, folds == k
        for i, (coef, g, b) in enumerate(_ridge_path(X[tr], y[tr], alphas,
                                                     None if F is None else F[tr])):
            pred = X[te] @ coef + b + (F[te] @ g if F is not None else 0.0)
            sse[i] += float(np.sum((pred - y[te]) ** 2))
    best = int(np.argmin(sse))
    coef, g, b = _ridge_path(X, y, (alphas[best],), F)[0]
    return OffsetRegressor(coef, b, fw, float(alphas[best]), kind,
                           float(g[0]) if F is not None else None)
