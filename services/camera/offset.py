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

import numpy as np

from services.camera.hog import MIRROR_CHANNELS


def descriptor(window: np.ndarray) -> np.ndarray:
    """(…, fh, fw, 31) window(s) → (…, fw·31) per-column channel sums (the φ above)."""
    w = np.asarray(window, dtype=np.float64)
    return w.sum(axis=-3).reshape(*w.shape[:-3], -1)


def mirror_descriptor(phi: np.ndarray, fw: int) -> np.ndarray:
    """φ of the mirrored window: columns reversed and channels permuted (hog.mirror_features)."""
    p = np.asarray(phi).reshape(*np.shape(phi)[:-1], fw, -1)
    return p[..., ::-1, :][..., MIRROR_CHANNELS].reshape(np.shape(phi))


@dataclass
class OffsetRegressor:
    """du / box width = coef·φ + intercept (intercept 0 by the mirror symmetry)."""

    coef: np.ndarray
    intercept: float
    fw: int
    alpha: float = 0.0

    def predict(self, window: np.ndarray) -> float:
        """Predicted horizontal offset of the true face centre, in box widths."""
        return float(descriptor(window) @ self.coef + self.intercept)

    def to_dict(self) -> dict:
        return {"coef": [float(c) for c in self.coef], "intercept": float(self.intercept),
                "fw": int(self.fw), "alpha": float(self.alpha)}

    @classmethod
    def from_dict(cls, d: dict) -> OffsetRegressor:
        return cls(np.asarray(d["coef"], dtype=np.float64), float(d["intercept"]),
                   int(d["fw"]), float(d.get("alpha", 0.0)))


def _ridge_path(X: np.ndarray, y: np.ndarray, alphas: tuple[float, ...]
                ) -> list[tuple[np.ndarray, float]]:
    """(coef, intercept) of ridge regression (centred, unpenalised intercept) for every α
    from one SVD: coef = V diag(s / (s² + α)) Uᵀ (y − ȳ)."""
    xm, ym = X.mean(axis=0), float(y.mean())
    u, sv, vt = np.linalg.svd(X - xm, full_matrices=False)
    uty = u.T @ (y - ym)
    out = []
    for a in alphas:
        coef = vt.T @ (sv / (sv**2 + a) * uty)
        out.append((coef, ym - float(xm @ coef)))
    return out


def fit_offset_regressor(windows: np.ndarray, frac: np.ndarray,
                         alphas: tuple[float, ...] = (0.1, 0.3, 1, 3, 10, 30, 100, 300),
                         seed: int = 0) -> OffsetRegressor:
    """Ridge fit of frac = (true centre u − peak u) / box width on the windows (N, fh, fw, 31),
    mirror-augmented; the ridge strength is chosen by 5-fold CV (a window and its mirror
    stay in the same fold)."""
    windows = np.asarray(windows, dtype=np.float64)
    frac = np.asarray(frac, dtype=np.float64).ravel()
    if len(windows) < 10:
        raise ValueError(f"offset regressor needs ≥ 10 windows, got {len(windows)}")
    fw = windows.shape[2]
    phi = descriptor(windows)
    X = np.vstack([phi, mirror_descriptor(phi, fw)])
    y = np.r_[frac, -frac]
    fold_of = np.empty(len(phi), np.int64)
    fold_of[np.random.default_rng(seed).permutation(len(phi))] = np.arange(len(phi)) % 5
    folds = np.r_[fold_of, fold_of]
    sse = np.zeros(len(alphas))
    for k in range(5):
        tr, te = folds != k, folds == k
        for i, (coef, b) in enumerate(_ridge_path(X[tr], y[tr], alphas)):
            sse[i] += float(np.sum((X[te] @ coef + b - y[te]) ** 2))
    best = int(np.argmin(sse))
    coef, b = _ridge_path(X, y, (alphas[best],))[0]
    return OffsetRegressor(coef, b, fw, float(alphas[best]))
