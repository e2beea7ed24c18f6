"""Uncertainty toolkit: first-order propagation, Mahalanobis gating, χ² ellipses, NEES.

Every pose that leaves a module carries a covariance; these helpers are the one place
where the algebra lives, so each service propagates and tests uncertainty the same way.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats

from forksight.geometry import wrap_angle

Array = NDArray[np.float64]


def propagate(J: ArrayLike, C: ArrayLike) -> Array:
    """First-order propagation C* = J C Jᵀ (thesis eq. 3.8, 6.10), symmetrised."""
    J = np.asarray(J, dtype=float)
    C = np.asarray(C, dtype=float)
    out = J @ C @ J.T
    return 0.5 * (out + out.T)


def block_diag(*blocks: ArrayLike) -> Array:
    """Independent inputs stacked as one covariance (thesis §6.3: uncorrelated blocks)."""
    mats = [np.atleast_2d(np.asarray(b, dtype=float)) for b in blocks]
    n = sum(m.shape[0] for m in mats)
    out = np.zeros((n, n))
    i = 0
    for m in mats:
        k = m.shape[0]
        out[i : i + k, i : i + k] = m
        i += k
    return out


def numerical_jacobian(
    f: Callable[[Array], ArrayLike],
    x: ArrayLike,
    eps: float | ArrayLike = 1e-6,
    angle_outputs: Sequence[int] = (),
) -> Array:
    """Central-difference Jacobian of f at x; used by tests to check every analytic one.

    ``angle_outputs`` lists output components that are angles: their differences are wrapped
    so a jump across ±pi does not masquerade as a huge derivative.
    """
    x = np.asarray(x, dtype=float).ravel()
    f0 = np.asarray(f(x), dtype=float).ravel()
    steps = np.broadcast_to(np.asarray(eps, dtype=float), x.shape)
    J = np.zeros((f0.size, x.size))
    for i in range(x.size):
        dx = np.zeros_like(x)
        dx[i] = steps[i]
        d = np.asarray(f(x + dx), dtype=float).ravel() - np.asarray(f(x - dx), dtype=float).ravel()
        for k in angle_outputs:
            d[k] = wrap_angle(d[k])
        J[:, i] = d / (2.0 * steps[i])
    return J


def mahalanobis2(e: ArrayLike, C: ArrayLike) -> float:
    """Squared Mahalanobis distance eᵀ C⁻¹ e, via a solve (never an explicit inverse)."""
    e = np.asarray(e, dtype=float).ravel()
    return float(e @ np.linalg.solve(np.asarray(C, dtype=float), e))


def mahalanobis(e: ArrayLike, C: ArrayLike) -> float:
    """Mahalanobis distance (thesis eq. 5.9 uses it to test laser–camera compatibility)."""
    return float(np.sqrt(max(mahalanobis2(e, C), 0.0)))


def mahalanobis2_batch(E: ArrayLike, C: ArrayLike) -> Array:
    """Squared distances for (N, d) errors against (N, d, d) or one (d, d) covariance."""
    E = np.asarray(E, dtype=float)
    C = np.asarray(C, dtype=float)
    if C.ndim == 2:
        C = np.broadcast_to(C, (E.shape[0], *C.shape))
    sol = np.linalg.solve(C, E[..., None])[..., 0]
    return np.einsum("nd,nd->n", E, sol)


def chi2_k2(p: float, dof: int = 2) -> float:
    """χ² quantile k² such that P(eᵀC⁻¹e ≤ k²) = p (thesis eq. 6.11–6.12 call it K)."""
    return float(stats.chi2.ppf(p, dof))


def prob_within(k2: ArrayLike, dof: int = 2) -> Array | float:
    """P(eᵀC⁻¹e ≤ k²); for dof = 2 this is 1 − exp(−k²/2) (thesis eq. 6.12)."""
    out = stats.chi2.cdf(np.asarray(k2, dtype=float), dof)
    return float(out) if np.ndim(out) == 0 else out


def ellipse_axes(C: ArrayLike, p: float = 0.95) -> tuple[float, float, float]:
    """Semi-axes (major, minor) and orientation (rad) of the p-confidence ellipse of C."""
    C = np.asarray(C, dtype=float)[:2, :2]
    w, V = np.linalg.eigh(C)
    k = np.sqrt(chi2_k2(p, 2))
    w = np.clip(w, 0.0, None)
    angle = float(np.arctan2(V[1, 1], V[0, 1]))
    return float(k * np.sqrt(w[1])), float(k * np.sqrt(w[0])), angle


def ellipse_points(mean: ArrayLike, C: ArrayLike, p: float = 0.95, n: int = 72) -> Array:
    """(n, 2) boundary of the p-confidence ellipse {x : (x−m)ᵀC⁻¹(x−m) = k²}."""
    m = np.asarray(mean, dtype=float).ravel()[:2]
    C = np.asarray(C, dtype=float)[:2, :2]
    L = np.linalg.cholesky(C + 1e-18 * np.eye(2))
    t = np.linspace(0.0, 2.0 * np.pi, n)
    circle = np.stack([np.cos(t), np.sin(t)], axis=1) * np.sqrt(chi2_k2(p, 2))
    return circle @ L.T + m


def ellipsoid_points(mean: ArrayLike, C: ArrayLike, p: float = 0.95, n: int = 24) -> Array:
    """(n, n, 3) surface grid of the p-confidence ellipsoid of a 3×3 covariance."""
    m = np.asarray(mean, dtype=float).ravel()[:3]
    L = np.linalg.cholesky(np.asarray(C, dtype=float)[:3, :3] + 1e-18 * np.eye(3))
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n), np.linspace(0, np.pi, n))
    sphere = np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], axis=-1)
    return sphere * np.sqrt(chi2_k2(p, 3)) @ L.T + m


def nees(errors: ArrayLike, covs: ArrayLike) -> Array:
    """Normalised estimation error squared per sample: eᵢᵀ Cᵢ⁻¹ eᵢ."""
    return mahalanobis2_batch(np.atleast_2d(np.asarray(errors, dtype=float)), covs)


def nees_band(n: int, dof: int, p: float = 0.95) -> tuple[float, float]:
    """Two-sided p band for the *mean* NEES of n independent dof-dimensional samples.

    n·mean(NEES) ~ χ²(n·dof) when the covariance is honest, so the band is the χ² quantiles
    divided by n (Bar-Shalom's consistency test).
    """
    lo = stats.chi2.ppf(0.5 * (1.0 - p), n * dof) / n
    hi = stats.chi2.ppf(0.5 * (1.0 + p), n * dof) / n
    return float(lo), float(hi)


def nees_consistent(
    errors: ArrayLike, covs: ArrayLike, p: float = 0.95
) -> tuple[bool, float, tuple[float, float]]:
    """Mean NEES and whether it lies in its χ² band: the covariance-honesty check."""
    e = np.atleast_2d(np.asarray(errors, dtype=float))
    vals = nees(e, covs)
    band = nees_band(e.shape[0], e.shape[1], p)
    m = float(np.mean(vals))
    return band[0] <= m <= band[1], m, band


def polar_to_cartesian(rho: ArrayLike, phi: ArrayLike) -> Array:
    rho = np.asarray(rho, dtype=float)
    phi = np.asarray(phi, dtype=float)
    return np.stack([rho * np.cos(phi), rho * np.sin(phi)], axis=-1)


def polar_to_cartesian_cov(
    rho: ArrayLike, phi: ArrayLike, sigma_rho: ArrayLike, sigma_phi: ArrayLike
) -> Array:
    """(N, 2, 2) covariance of each laser point from range and bearing noise.

    Thesis eq. 3.4–3.8: p = ρ[cos φ, sin φ], J = [[cos φ, −ρ sin φ], [sin φ, ρ cos φ]],
    C_p = J diag(σρ², σφ²) Jᵀ — vectorised over all points.
    """
    rho = np.asarray(rho, dtype=float)
    phi = np.asarray(phi, dtype=float)
    c, s = np.cos(phi), np.sin(phi)
    vr = np.broadcast_to(np.asarray(sigma_rho, dtype=float) ** 2, rho.shape)
    vp = np.broadcast_to(np.asarray(sigma_phi, dtype=float) ** 2, rho.shape) * rho**2
    out = np.empty(rho.shape + (2, 2))
    out[..., 0, 0] = c * c * vr + s * s * vp
    out[..., 1, 1] = s * s * vr + c * c * vp
    out[..., 0, 1] = out[..., 1, 0] = c * s * (vr - vp)
    return out


def is_covariance(C: ArrayLike, tol: float = 1e-12) -> bool:
    """Symmetric and positive semi-definite (within tol)."""
    C = np.asarray(C, dtype=float)
    if C.ndim != 2 or C.shape[0] != C.shape[1] or not np.all(np.isfinite(C)):
        return False
    if not np.allclose(C, C.T, atol=tol * max(1.0, float(np.abs(C).max()))):
        return False
    return bool(
        np.linalg.eigvalsh(0.5 * (C + C.T)).min() >= -tol * max(1.0, float(np.abs(C).max()))
    )
