"""Admissible error region of the fork entry (thesis §6.2, eq. 6.1–6.2, Fig. 6.7–6.11).

The vehicle reaches the reference pose (``standoff`` in front of the face) with an error
e = [x, y, θ] in the reference pose's axes, then drives straight along its own heading by
``travel = standoff − clearance``. Each tine side is a line y(X) = y + (X − X₀)·tanθ + o/cosθ
(X₀ = x − standoff, o = lateral coordinate of the side in the fork frame); the blocks that
bound a tine's opening are missed iff that line stays inside the opening at the two check
points of Fig. 6.5: P₁ on the front face and P₂ at the deepest block depth the tine tip
reaches (taken at the deeper tip corner: conservative by ≤ w·sinθ). Two sides × two tines ×
two check points = the thesis's eight boundary functions; their intersection is the region.
The region is nearly convex: chords between boundary intersections (the polygon of Fig.
6.11) stray outside by micrometres, so the polygon is shrunk about the origin until it lies
inside. The carriage (fork root) must also stop before the face: ``x_max``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from forksight.profiles import ForkProfile, PalletProfile

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Constraint:
    """One boundary function h(x, y, θ) of eq. 6.1."""

    tine: int
    side: int  # +1: tine's left side vs the opening's upper edge; -1: right side vs lower edge
    check: str  # "face" (P₁) or "tip" (P₂)
    offset: float  # o: lateral coordinate of the tine side in the fork frame (±F_i/2 ± F_w/2)
    bound: float  # P_h: y of the opening edge in the pallet frame


class AdmissibleRegion:
    """Region of reference-pose errors [x, y, θ] whose straight fork entry hits no block."""

    def __init__(
        self,
        pallet: PalletProfile,
        fork: ForkProfile,
        standoff: float,
        clearance: float = 0.05,
        body_half_width: float = 0.45,
    ) -> None:
        if standoff < fork.tine_length:
            raise ValueError("standoff shorter than the tines: forks would start inside the pallet")
        self.pallet = pallet
        self.fork = fork
        self.standoff = float(standoff)
        self.clearance = float(clearance)
        self.travel = self.standoff - self.clearance
        rows = sorted(
            (xc - dx / 2, xc + dx / 2)
            for xc, dx in zip(pallet.row_centers_x, pallet.row_depths, strict=True)
        )
        self.rows = np.asarray(rows)
        self.x_front = float(self.rows[:, 0].min())
        self.body_half_width = float(body_half_width)
        self.block_y_extent = float(
            max(
                abs(c) + w / 2
                for c, w in zip(pallet.column_centers_y, pallet.column_widths, strict=True)
            )
        )
        openings = pallet.openings()
        cons: list[Constraint] = []
        self.feasible = True
        for j, c in enumerate(fork.tine_centers_y()):
            lo, hi = min(openings, key=lambda o, c=c: abs(0.5 * (o[0] + o[1]) - c))
            if hi - lo <= fork.tine_width:
                self.feasible = False
            for check in ("face", "tip"):
                cons.append(Constraint(j, +1, check, c + fork.tine_width / 2, hi))
                cons.append(Constraint(j, -1, check, c - fork.tine_width / 2, lo))
        self.constraints = cons

    # ------------------------------------------------------------------ boundary functions

    @cached_property
    def _arrays(self) -> tuple[Array, Array, Array, Array]:
        side = np.array([c.side for c in self.constraints], dtype=float)
        tip = np.array([c.check == "tip" for c in self.constraints])
        off = np.array([c.offset for c in self.constraints])
        bound = np.array([c.bound for c in self.constraints])
        return side, tip, off, bound

    @cached_property
    def _centres(self) -> Array:
        cy = self.fork.tine_centers_y()
        return np.array([cy[c.tine] for c in self.constraints])

    def _deepest_block_x(self, X: Array) -> Array:
        """Largest block depth ≤ X (the tine's reach), or -inf if it reaches no block."""
        X = np.asarray(X, dtype=float)
        v = np.full(X.shape, -np.inf)
        for a, b in self.rows:  # sorted by depth: deeper rows override
            v = np.where(X >= a, np.minimum(b, X), v)
        return v

    def boundary(self, theta: ArrayLike, x: ArrayLike = 0.0) -> Array:
        """y where each constraint is active, shape (8, *broadcast(theta, x)).

        Upper constraints read y ≤ g, lower ones y ≥ g (eq. 6.1 solved for y).
        """
        side, tip, off, bound = self._arrays
        th, xx = np.broadcast_arrays(np.asarray(theta, dtype=float), np.asarray(x, dtype=float))
        th = th[None]
        xx = xx[None]
        shp = (len(self.constraints),) + (1,) * (th.ndim - 1)
        off = off.reshape(shp)
        bound = bound.reshape(shp)
        tip = tip.reshape(shp)
        X0 = xx - self.standoff
        # P₂: the deeper tip corner of the tine after the full travel, clamped to the deepest
        # block depth it reaches (the deeper corner, so a tip edge cutting a row's front
        # corner is caught; the side line bounds the whole tine, so this is conservative)
        centre = self._centres.reshape(shp)
        X_corner = (
            X0
            + (self.travel + self.fork.tine_length) * np.cos(th)
            - centre * np.sin(th)
            + 0.5 * self.fork.tine_width * np.abs(np.sin(th))
        )
        Xc = np.where(tip, self._deepest_block_x(X_corner), self.x_front)
        g = bound - (Xc - X0) * np.tan(th) - off / np.cos(th)  # eq. 6.1
        unreachable = ~np.isfinite(Xc)
        side = side.reshape(shp)
        return np.where(unreachable, np.where(side > 0, np.inf, -np.inf), g)

    def y_bounds(self, theta: ArrayLike, xs: ArrayLike = (0.0,)) -> tuple[Array, Array]:
        """Admissible y interval per θ, valid for every x in ``xs`` (intersection)."""
        side = self._arrays[0]
        th = np.asarray(theta, dtype=float)
        up = np.full(th.shape, np.inf)
        lo = np.full(th.shape, -np.inf)
        for x in np.atleast_1d(np.asarray(xs, dtype=float)):
            g = self.boundary(th, x)
            up = np.minimum(up, g[side > 0].min(axis=0))
            lo = np.maximum(lo, g[side < 0].max(axis=0))
        return lo, up

    def x_max(self, theta: ArrayLike, y: ArrayLike | None = None) -> Array:
        """Longitudinal limit: the carriage front must stop before the face blocks. Its corner
        that reaches a block lies at most (block extent + |y_end|)/cosθ from the fork axis; without
        y the full body half-width is assumed (conservative)."""
        th = np.asarray(theta, dtype=float)
        h = self.body_half_width
        if y is not None:
            y_end = np.asarray(y, dtype=float) + self.travel * np.sin(th)  # carriage at the end
            h = np.minimum(h, (self.block_y_extent + np.abs(y_end)) / np.cos(th))
        return (
            self.clearance
            + self.travel * (1.0 - np.cos(th))
            - h * np.abs(np.sin(th))
            + self.x_front
        )

    def contains(self, x: ArrayLike, y: ArrayLike, theta: ArrayLike) -> Array:
        """Exact membership of errors (arrays broadcast together)."""
        side = self._arrays[0]
        g = self.boundary(theta, x)
        y = np.asarray(y, dtype=float)
        ok = np.all(y[None] <= g[side > 0], axis=0) & np.all(y[None] >= g[side < 0], axis=0)
        return ok & (np.asarray(x) <= self.x_max(theta, y)) & self.feasible

    # ------------------------------------------------------------------ 2D region and polygon

    def _envelopes(self, t: Array, xs: Array) -> tuple[Array, Array]:
        """Upper (y ≤ g) and lower (y ≥ g) boundary functions for every x in xs, (K, T) each."""
        side = self._arrays[0]
        g = np.concatenate([self.boundary(t, x) for x in xs], axis=0)
        s = np.tile(side, len(xs))
        return g[s > 0], g[s < 0]

    def theta_limits(
        self, xs: ArrayLike = (0.0,), span: float = 0.4, n: int = 401
    ) -> tuple[float, float] | None:
        """θ interval around 0 where the y interval is non-empty (None when empty).

        Dense grid, then linear interpolation of the width's zero crossing (the boundary
        functions are smooth at this scale: the interpolation error is ~1e-9 rad).
        """
        if not self.feasible:
            return None
        xs = np.atleast_1d(np.asarray(xs, dtype=float))
        t = np.linspace(-span, span, n)
        gu, gl = self._envelopes(t, xs)
        w = gu.min(axis=0) - gl.max(axis=0)
        i0 = n // 2
        if w[i0] <= 0.0:
            return None
        neg = np.flatnonzero(w[:i0] <= 0.0)
        pos = np.flatnonzero(w[i0:] <= 0.0)
        if neg.size:
            i = neg[-1]
            lo = t[i] + w[i] * (t[i + 1] - t[i]) / (w[i] - w[i + 1])
        else:
            lo = -span
        if pos.size:
            i = i0 + pos[0]
            hi = t[i - 1] + w[i - 1] * (t[i] - t[i - 1]) / (w[i - 1] - w[i])
        else:
            hi = span
        return float(lo), float(hi)

    def polygon(self, xs: ArrayLike = (0.0,), n_grid: int = 401) -> Array:
        """Polygonal approximation (Fig. 6.11): vertices (y, θ), counter-clockwise.

        Vertices are the θ-extremes of the region and every intersection of two boundary
        functions on the envelope; edges are straight chords between them.
        """
        xs = np.atleast_1d(np.asarray(xs, dtype=float))
        lim = self.theta_limits(xs)
        if lim is None:
            return np.zeros((0, 2))
        t0, t1 = lim
        t = np.linspace(t0, t1, n_grid)
        gu, gl = self._envelopes(t, xs)
        sides = []
        for g, upper in ((gu, True), (gl, False)):
            active = g.argmin(axis=0) if upper else g.argmax(axis=0)
            idx = np.flatnonzero(np.diff(active) != 0)
            a, b = active[idx], active[idx + 1]
            d0 = g[a, idx] - g[b, idx]
            d1 = g[a, idx + 1] - g[b, idx + 1]
            den = np.where(d0 != d1, d0 - d1, 1.0)
            ts = np.clip(t[idx] + d0 * (t[idx + 1] - t[idx]) / den, t[idx], t[idx + 1])
            if ts.size:
                gs = self._envelopes(ts, xs)[0 if upper else 1]
                ys = gs.min(axis=0) if upper else gs.max(axis=0)
            else:
                ys = ts
            sides.append(np.column_stack([ys, ts]))
        ends_lo, ends_up = self.y_bounds(np.array([t0, t1]), xs)
        mid = 0.5 * (ends_lo + ends_up)
        P = np.vstack([[mid[0], t0], sides[0], [mid[1], t1], sides[1][::-1]])
        keep = np.r_[True, np.any(np.abs(np.diff(P, axis=0)) > 1e-12, axis=1)]
        P = P[keep]  # two x values can cross at the same vertex
        if _signed_area(P) < 0:
            P = P[::-1]
        return self._shrink_inside(P, xs)

    def _shrink_inside(self, P: Array, xs: Array, per_edge: int = 24) -> Array:
        """Chords of a slightly concave boundary stray outside by micrometres; scale the
        polygon about the origin (the target pose) until every edge point is admissible,
        so the polygon is a true inner approximation."""
        t = np.linspace(0.0, 1.0, per_edge)[:, None]
        edge = np.vstack([P[i] + t * (P[(i + 1) % len(P)] - P[i]) for i in range(len(P))])
        lo, up = self.y_bounds(edge[:, 1], xs)
        viol = np.maximum(np.maximum(edge[:, 0] - up, lo - edge[:, 0]), 0.0)
        if not viol.any():
            return P
        # scaling by (1 − s) gains about s · (tangent intercept) ≈ s · (margin at θ = 0) of
        # margin on a near-linear boundary: first guess twice what that needs
        lo0, up0 = self.y_bounds(np.zeros(1), xs)
        c0 = float(min(up0[0], -lo0[0]))
        if c0 <= 0.0:
            return P
        shrink = min(0.05, 2.0 * float(viol.max()) / c0 + 1e-9)
        for _ in range(8):
            q = edge * (1.0 - shrink)
            lo, up = self.y_bounds(q[:, 1], xs)
            if np.all((q[:, 0] >= lo) & (q[:, 0] <= up)):
                return P * (1.0 - shrink)
            shrink = min(0.5, 2.0 * shrink)
        return P * (1.0 - shrink)

    def exact_area(self, xs: ArrayLike = (0.0,), n: int = 20001) -> float:
        """Area of the region bounded by the nonlinear functions (integral of the y width)."""
        lim = self.theta_limits(xs)
        if lim is None:
            return 0.0
        t = np.linspace(lim[0], lim[1], n)
        lo, up = self.y_bounds(t, xs)
        return float(np.trapezoid(np.clip(up - lo, 0.0, None), t))

    def area_error(self, xs: ArrayLike = (0.0,)) -> float:
        """Eq. 6.2: ΔArea = (A_poly − A_boundaries) / A_boundaries."""
        a_exact = self.exact_area(xs)
        if a_exact <= 0.0:
            return float("nan")
        return (abs(_signed_area(self.polygon(xs))) - a_exact) / a_exact

    def volume(self, x_lo: float = -0.1, x_hi: float | None = None, n: int = 41) -> float:
        """Optional 3D admissible volume (Fig. 6.7) over x ∈ [x_lo, x_hi], in m·m·rad."""
        x_hi = self.clearance if x_hi is None else x_hi
        xs = np.linspace(x_lo, x_hi, n)
        areas = []
        for x in xs:
            lim = self.theta_limits([x])
            if lim is None:
                areas.append(0.0)
                continue
            t = np.linspace(lim[0], lim[1], 2001)
            lo, up = self.y_bounds(t, [x])
            w = np.where(x <= self.x_max(t), np.clip(up - lo, 0.0, None), 0.0)
            areas.append(float(np.trapezoid(w, t)))
        return float(np.trapezoid(areas, xs))


def _signed_area(P: Array) -> float:
    if len(P) < 3:
        return 0.0
    x, y = P[:, 0], P[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def polygon_area(P: ArrayLike) -> float:
    return abs(_signed_area(np.asarray(P, dtype=float)))
