"""Safety probability: the largest error ellipse inscribed in the admissible region (§6.3).

The reference-pose error e is Gaussian with covariance C (centred at the origin: the region
is built around the target pose). The largest k with {e : eᵀC⁻¹e ≤ k²} inside the polygon is
the Mahalanobis distance from the origin to the polygon boundary; every point of that
ellipse is admissible, so P(safe) ≥ P(inside the ellipse) = 1 − exp(−k²/2) (eq. 6.11).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize, special, stats

from services.safety.region import AdmissibleRegion

Array = NDArray[np.float64]


def tangent_k_line(a: float, b: float, phi: float, m: float, q: float) -> float:
    """Eq. 6.13: scale k at which the ellipse (semi-axes a, b, orientation φ, centred at the
    origin) becomes tangent to the line v = m·u + q.

    k²(u) = [(u cosφ + (mu+q) sinφ)² / a² + (−u sinφ + (mu+q) cosφ)² / b²] is a quadratic in
    u; tangency is its minimum (the double root of eq. 6.13).
    """
    c, s = np.cos(phi), np.sin(phi)
    # k²(u) = A u² + 2 B u + D with the two rotated coordinates linear in u
    p1, r1 = c + m * s, q * s  # first coordinate = p1 u + r1
    p2, r2 = -s + m * c, q * c
    A = p1**2 / a**2 + p2**2 / b**2
    B = p1 * r1 / a**2 + p2 * r2 / b**2
    D = r1**2 / a**2 + r2**2 / b**2
    k2 = D - B**2 / A if A > 0 else D
    return float(np.sqrt(max(k2, 0.0)))


def inscribed_k(polygon: ArrayLike, C: ArrayLike, center: ArrayLike = (0.0, 0.0)) -> float:
    """Largest k with the k-ellipse of C at ``center`` inside the polygon (0 if outside).

    Exact tangent test per edge (eq. 6.13) done in whitened coordinates, where the ellipse is
    a circle and the tangent condition becomes the distance to the edge *segment* (so a
    non-convex polygon is handled too).
    """
    P = np.asarray(polygon, dtype=float)
    if len(P) < 3:
        return 0.0
    c0 = np.asarray(center, dtype=float)
    if not _inside(P, c0):
        return 0.0
    C = np.asarray(C, dtype=float)
    # a (near-)singular covariance is a degenerate ellipse: regularise just enough to factor
    L = np.linalg.cholesky(C + max(1e-18, 1e-12 * float(np.trace(C))) * np.eye(2))
    W = np.linalg.solve(L, (P - c0).T).T  # whitened vertices
    A, B = W, np.roll(W, -1, axis=0)
    d = B - A
    t = np.clip(
        -np.einsum("ij,ij->i", A, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-300), 0, 1
    )
    closest = A + t[:, None] * d
    return float(np.sqrt(np.einsum("ij,ij->i", closest, closest).min()))


def _inside(P: Array, pt: Array) -> bool:
    x, y = P[:, 0], P[:, 1]
    x2, y2 = np.roll(x, -1), np.roll(y, -1)
    cond = (y > pt[1]) != (y2 > pt[1])
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        xi = x + (pt[1] - y) * (x2 - x) / np.where(y2 != y, y2 - y, 1e-300)
    return bool(np.count_nonzero(cond & (pt[0] < xi)) % 2 == 1)


def p_from_k(k: float, dof: int = 2) -> float:
    """Probability mass inside the k-ellipse: 1 − exp(−k²/2) in 2D (eq. 6.11), χ² CDF in 3D."""
    if dof == 2:
        return float(1.0 - np.exp(-0.5 * k * k))
    return float(stats.chi2.cdf(k * k, dof))


def inscribed_k_3d(region: AdmissibleRegion, C: ArrayLike, span_sigma: float = 6.0) -> float:
    """3D version: distance from the origin to the nearest boundary surface of the admissible
    volume in the metric of C (errors ordered [x, y, θ]). The volume is an intersection of the
    eight sets y ≶ g_c(x, θ) and x ≤ x_max(θ), so the inscribed ellipsoid is the minimum over
    the surfaces. Grid search then a local polish.
    """
    C = np.asarray(C, dtype=float)
    if not region.feasible or not region.contains(0.0, 0.0, 0.0):
        return 0.0
    Ci = np.linalg.inv(C + max(1e-18, 1e-12 * float(np.trace(C))) * np.eye(3))
    sx, st = np.sqrt(C[0, 0]), np.sqrt(C[2, 2])
    xg = np.linspace(-span_sigma * sx, span_sigma * sx, 61)
    tg = np.linspace(-span_sigma * st, span_sigma * st, 121)
    X, T = np.meshgrid(xg, tg, indexing="ij")
    G = region.boundary(T, X)  # (8, nx, nt)

    def m2(x: Array, y: Array, t: Array) -> Array:
        E = np.stack([x, y, t], axis=-1)
        return np.einsum("...i,ij,...j->...", E, Ci, E)

    best = np.inf
    for c in range(G.shape[0]):
        vals = m2(X, G[c], T)
        i = np.unravel_index(np.argmin(vals), vals.shape)

        def f(v: Array, c=c) -> float:
            g = region.boundary(np.array([v[1]]), np.array([v[0]]))[c, 0]
            return float(m2(np.array(v[0]), np.array(g), np.array(v[1])))

        res = optimize.minimize(
            f,
            [X[i], T[i]],
            method="Nelder-Mead",
            options={"xatol": 1e-7, "fatol": 1e-9, "maxiter": 200},
        )
        best = min(best, float(vals[i]), float(res.fun))
    # carriage plane x = x_max(θ)
    xm = region.x_max(tg)
    best = min(best, float(m2(xm, np.zeros_like(tg), tg).min()))
    # the ellipsoid may touch x_max at y ≠ 0: minimise over y in closed form per θ
    for t, xv in zip(tg, xm, strict=True):
        # min over y of [xv, y, t] Ci [xv, y, t]ᵀ
        y = -(Ci[1, 0] * xv + Ci[1, 2] * t) / Ci[1, 1]
        best = min(best, float(m2(np.array(xv), np.array(y), np.array(t))))
    return float(np.sqrt(max(best, 0.0)))


_POLY_CACHE: dict[tuple, Array] = {}


def _polygon(region: AdmissibleRegion, xs: tuple[float, ...]) -> Array:
    key = (
        region.pallet,
        region.fork,
        region.standoff,
        region.clearance,
        region.body_half_width,
        xs,
    )
    if key not in _POLY_CACHE:
        if len(_POLY_CACHE) > 4096:
            _POLY_CACHE.clear()
        _POLY_CACHE[key] = region.polygon(xs)
    return _POLY_CACHE[key]


def warm_polygon_cache(region: AdmissibleRegion, max_band: float = 0.08) -> int:
    """Precompute the polygons of the symmetric x bands ±1 mm … ±max_band (what
    :func:`safety_probability` asks for when the carriage limit is not active), so a pick
    request never pays for one. Returns the number of polygons built."""
    n = 0
    for i in range(1, int(round(max_band / 1e-3)) + 1):
        x = float(np.ceil(i - 1e-9) * 1e-3)
        _polygon(region, tuple(np.unique(np.array([float(np.floor(-i + 1e-9) * 1e-3), 0.0, x]))))
        n += 1
    return n


@dataclass
class SafetyResult:
    """Outcome of the inscribed-ellipse check for one reference pose."""

    k: float  # 2D inscribed k in (y, θ)
    p_ellipse: float  # 1 − exp(−k²/2)
    p_x_outside: float  # P(longitudinal error outside the x band the polygon was built for)
    p_safe: float  # conservative: p_ellipse − p_x_outside
    polygon: Array  # (V, 2) in (y, θ)
    x_band: tuple[float, float]
    cov_local: Array  # 3×3 [x, y, θ] in the reference pose's axes
    k3: float | None = None
    p3: float | None = None
    notes: list[str] = field(default_factory=list)


def safety_probability(
    region: AdmissibleRegion,
    cov_local: ArrayLike,
    x_sigma: float = 4.0,
    with_3d: bool = False,
) -> SafetyResult:
    """P(safe) for a reference-pose error ~ N(0, cov_local).

    The 2D polygon (thesis) is built for every x in a band of ±x_sigma·σₓ (clipped at the
    carriage limit), so it holds for all those x; the chance of x leaving the band is
    subtracted (union bound). With 4σ that costs 6e-5.
    """
    C = np.asarray(cov_local, dtype=float)
    sx = float(np.sqrt(max(C[0, 0], 0.0)))
    notes: list[str] = []
    st = float(np.sqrt(max(C[2, 2], 0.0)))
    # carriage limit, valid for |θ| ≤ θ_c = min(x_sigma·σθ, 10°); quantised down to 1 mm
    theta_c = min(x_sigma * st, float(np.deg2rad(10.0)))
    lim = float(np.floor(float(region.x_max(theta_c)) / 1e-3) * 1e-3)
    # band ±x_sigma·σₓ rounded outwards to 1 mm (repeated decisions reuse the polygon)
    x_lo = float(np.floor(-x_sigma * sx / 1e-3) * 1e-3)
    x_hi = float(np.ceil(x_sigma * sx / 1e-3) * 1e-3)
    carriage = x_hi >= lim
    if carriage:
        x_hi = lim
    if x_hi <= x_lo:
        x_hi = x_lo = min(0.0, lim)
        notes.append("longitudinal error band collapsed at the carriage limit")
    poly = _polygon(region, tuple(np.unique(np.array([x_lo, 0.0, x_hi]))))
    C2 = C[1:, 1:]
    k = inscribed_k(poly, C2) if len(poly) else 0.0
    p2 = p_from_k(k, 2)
    # P(x outside the band) — and, when the carriage limit bounds it, P(|θ| > θ_c)
    if sx > 0:
        p_out = float(special.ndtr(x_lo / sx) + special.ndtr(-x_hi / sx))
    else:
        p_out = 0.0 if x_lo <= 0.0 <= x_hi else 1.0
    if carriage and st > 0:
        p_out += float(2.0 * special.ndtr(-theta_c / st))
    res = SafetyResult(
        k=k,
        p_ellipse=p2,
        p_x_outside=p_out,
        p_safe=max(0.0, p2 - p_out),
        polygon=poly,
        x_band=(x_lo, x_hi),
        cov_local=C,
        notes=notes,
    )
    if with_3d:
        res.k3 = inscribed_k_3d(region, C)
        res.p3 = p_from_k(res.k3, 3)
    return res
