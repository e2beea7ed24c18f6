"""Local matching of the pallet model in the ROI (thesis §3.3.1, eq. 3.9–3.13).

Each laser point is compared with the intersection of its own beam with the model edge it
hits first (eq. 3.10–3.12): the residual is the range difference along the beam, and its
variance propagates the point's range and bearing noise and the model tolerance of the
edge's end points (eq. 3.9). Levenberg–Marquardt (scipy) minimises the Mahalanobis
distances (eq. 3.13); the intersections move with the model inside the cost function and
the beams are re-associated with the model edges between LM runs, as an ICP does. All
beams × all edges are handled at once.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import leastsq

try:  # MINPACK's lmder itself, as leastsq calls it (see _lm)
    from scipy.optimize._minpack import _lmder
except ImportError:  # pragma: no cover - a scipy without the private module
    _lmder = None

from .model import PalletModel
from .silhouette import EMPTY, Silhouettes, corner_bearing_pose, corner_points


@dataclass
class RayHits:
    """Model edge each beam hits and the derivatives of that range."""

    rho: np.ndarray  # (n,) predicted range, inf = beam misses the model
    edge: np.ndarray  # (n,) edge index, −1 = miss
    lam: np.ndarray  # (n,) position of the hit along the edge [0, 1]
    d_pose: np.ndarray  # (n, 3) ∂ρ/∂[x, y, θ]
    d_phi: np.ndarray  # (n,) ∂ρ/∂φ
    d_q: np.ndarray  # (n, 4) ∂ρ/∂[cx, cy, depth, width] of the hit edge's block
    edge_len: np.ndarray  # (n,) length of the hit edge


def _rot(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def _facing(pose: np.ndarray, model: PalletModel,
            ends: tuple[np.ndarray, np.ndarray] | None = None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices and laser-frame end points of the model edges facing the scanner."""
    R = _rot(pose[2])
    E = model.block.size
    P = _stacked(model, ends) @ R.T  # a, b and normals rotated in one product (same rows)
    AB = P[:2 * E] + pose[:2]
    A, B = AB[:E], AB[E:]
    ev = np.nonzero((P[2 * E:] * (A + B)).sum(axis=1) < 0)[0]  # outward normal faces origin
    return ev, A[ev], B[ev]


def _stacked(model: PalletModel, ends: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
    """(3E, 2) [a; b; normal] in the pallet frame, cached per model and end-point set (the
    shrunk sets are cached objects of the model, so their identity is the key)."""
    cache = model.__dict__.get("_stacked")
    if cache is None:
        cache = {}
        object.__setattr__(model, "_stacked", cache)
    a_p, b_p = model.ends if ends is None else ends
    hit = cache.get(id(a_p))
    if hit is None or hit[0] is not a_p or hit[1] is not b_p:
        if len(cache) > 16:  # callers' own end-point arrays: keep the cache small
            cache.clear()
        hit = (a_p, b_p, np.concatenate([a_p, b_p, model.normal]))
        cache[id(a_p)] = hit
    return hit[2]


def _dense_rho(phi: np.ndarray, A: np.ndarray, B: np.ndarray, margin: float,
               trig: tuple[np.ndarray, np.ndarray] | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """(n, E) range of every beam to every edge A→B, inf where it misses (and the mask)."""
    d = B - A
    if trig is None:
        cu, su = np.cos(phi)[:, None], np.sin(phi)[:, None]
    else:
        cu, su = trig
    D = cu * d[None, :, 1]  # (n, E); in place below: this runs for every beam × edge
    D -= su * d[None, :, 0]
    N = A[:, 0] * B[:, 1] - A[:, 1] * B[:, 0]
    lam = A[None, :, 0] * su
    lam -= A[None, :, 1] * cu
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = N[None, :] / D
        lam /= D
    if margin == 0.0:  # scalar bounds: no (1, E) broadcast
        lo, hi = 0.0, 1.0
    else:
        m = margin / np.hypot(d[:, 0], d[:, 1])[None, :]
        lo, hi = -m, 1.0 + m
    ok = np.abs(D) > 1e-9
    ok &= lam >= lo
    ok &= lam <= hi
    ok &= rho > 0
    np.copyto(rho, np.inf, where=~ok)
    return ok, rho


def _dense_hits(phi: np.ndarray, A: np.ndarray, B: np.ndarray, margin: float,
                trig: tuple[np.ndarray, np.ndarray] | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """(k, ρ): index into A/B of the nearest edge each beam crosses (every beam × every
    edge at once) and its range, inf = none. ``trig``: cos φ, sin φ as (n, 1) columns if
    the caller has them (the ICP casts the same beams at every iteration)."""
    _, rho = _dense_rho(phi, A, B, margin, trig)
    k = np.argmin(rho, axis=1)
    return k, rho[np.arange(len(phi)), k]


def first_hits(phi: np.ndarray, pose: np.ndarray, model: PalletModel,
               margin: float = 0.0, ends: tuple[np.ndarray, np.ndarray] | None = None,
               trig: tuple[np.ndarray, np.ndarray] | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """(edge, ρ) of the first model edge facing the scanner that each beam crosses.

    Beam u(φ) meets edge A→B at ρ = (A × B) / (u × (B − A)) with hit parameter
    λ = (A × u) / (u × (B − A)) (eq. 3.11–3.12 in vector form); ``margin`` (m) extends
    every edge at both ends; ``trig`` as in ``_dense_hits``.
    """
    ev, A, B = _facing(pose, model, ends)
    k, rr = _dense_hits(phi, A, B, margin, trig)
    return np.where(np.isfinite(rr), ev[k], -1), rr


def first_hits_sets(phi: np.ndarray, pose: np.ndarray, model: PalletModel,
                    ends_sets: list[tuple[np.ndarray, np.ndarray]], margin: float = 0.0
                    ) -> list[np.ndarray]:
    """``first_hits(phi, pose, model, margin, ends)[0]`` for several end-point sets (the
    wear-shrunk and -grown models of the whole-model checks) in one every-beam × every-edge
    pass: each set's facing edges are columns of one array and each set takes its own
    nearest hit, so the edges are the same as from one call per set."""
    sets = [_facing(pose, model, e) for e in ends_sets]
    _, rho = _dense_rho(phi, np.concatenate([a for _, a, _ in sets]),
                        np.concatenate([b for _, _, b in sets]), margin)
    out, o, rows = [], 0, np.arange(len(phi))
    for ev, _, _ in sets:
        r = rho[:, o:o + ev.size]
        o += ev.size
        k = np.argmin(r, axis=1)
        out.append(np.where(np.isfinite(r[rows, k]), ev[k], -1))
    return out


def _edge_table(model: PalletModel) -> np.ndarray:
    """(E, 13) per-edge constants in the pallet frame, cached per model: a, b, d = b − a,
    a × b, |d|, 1/|d|², corner signs of a and b (one gather per call instead of many)."""
    cached = model.__dict__.get("_edge_table")
    if cached is None:
        a_p, b_p = model.ends
        d = b_p - a_p
        ln = np.hypot(d[:, 0], d[:, 1])
        cached = np.column_stack([a_p, b_p, d, a_p[:, 0] * b_p[:, 1] - a_p[:, 1] * b_p[:, 0],
                                  ln, 1.0 / ln**2, model.sign_a, model.sign_b])
        object.__setattr__(model, "_edge_table", cached)
    return cached


def _edge_rows(model: PalletModel) -> np.ndarray:
    """``_edge_table`` transposed, (13, E) C-contiguous (cached): a gather along axis 1
    gives 13 contiguous rows, where the (n, 13) gather's columns are strided views that
    every later elementwise operation walks slowly."""
    cached = model.__dict__.get("_edge_rows")
    if cached is None:
        cached = np.ascontiguousarray(_edge_table(model).T)
        object.__setattr__(model, "_edge_rows", cached)
    return cached


def edge_hits(phi: np.ndarray, pose: np.ndarray, model: PalletModel,
              edge: np.ndarray, pose_jac: bool = True,
              trig: tuple[np.ndarray, np.ndarray] | None = None) -> RayHits:
    """Range of each beam's intersection with its given edge and its derivatives with
    respect to the pose, the bearing and the edge's block tolerance parameters
    (eq. 3.12 differentiated; the Jacobians feed eq. 3.5 and eq. 3.14). Worked in the
    pallet frame, where the edge is constant: with u' = Rᵀu and t' = Rᵀt,
    ρ = (a × b + t' × d) / (u' × d) (eq. 3.11–3.12), the hit p = ρu' − t' and
    ∂ρ/∂a = (b − p)⊥/D, ∂ρ/∂b = (p − a)⊥/D with v⊥ = (v_y, −v_x). Without ``pose_jac``
    the pose derivatives are left out (``d_pose`` has no columns): the association and
    the weights between LM runs do not need them. ``trig``: cos φ, sin φ if the caller
    has them."""
    hit = edge >= 0
    every = bool(hit.all())  # (the coupled beams): no miss to mask below
    ax, ay, bx, by, dpx, dpy, n0, ln, il2, sax, say, sbx, sby = np.take(
        _edge_rows(model), edge if every else np.where(hit, edge, 0), axis=1)
    c, s = np.cos(pose[2]), np.sin(pose[2])
    tx, ty = c * pose[0] + s * pose[1], -s * pose[0] + c * pose[1]  # t' = Rᵀ t
    cu, su = (np.cos(phi), np.sin(phi)) if trig is None else trig
    ux, uy = c * cu + s * su, c * su - s * cu  # u' = Rᵀ u
    D = ux * dpy - uy * dpx
    D = np.where((np.abs(D) > 1e-12) if every else hit & (np.abs(D) > 1e-12), D, 1e-12)
    iD = 1.0 / D
    rho = (n0 + tx * dpy - ty * dpx) * iD
    px, py = rho * ux - tx, rho * uy - ty  # the hit in the pallet frame
    qax, qay = px - ax, py - ay
    lam = (qax * dpx + qay * dpy) * il2
    ud = ux * dpx + uy * dpy  # u · d
    d_phi = rho * ud * iD  # ∂D/∂φ = −u·d
    if pose_jac:
        d_pose = np.empty((rho.size, 3))
        dx, dy = c * dpx - s * dpy, s * dpx + c * dpy  # d in the laser frame
        np.multiply(dy, iD, out=d_pose[:, 0])
        np.multiply(-dx, iD, out=d_pose[:, 1])
        d_pose[:, 2] = (tx * dpx + ty * dpy - rho * ud) * iD  # (t·d − ρ u·d) / D
    else:
        d_pose = np.empty((rho.size, 0))
    # ∂ρ/∂[cx, cy, depth, width] of the block: its end points move by [1, 1, s/2, s/2]
    d_q = np.empty((rho.size, 4))
    np.multiply(dpy, iD, out=d_q[:, 0])
    np.multiply(-dpx, iD, out=d_q[:, 1])
    d_q[:, 2] = 0.5 * ((by - py) * sax + qay * sbx) * iD
    d_q[:, 3] = -0.5 * ((bx - px) * say + qax * sby) * iD
    if every:
        return RayHits(rho, edge, lam, d_pose, d_phi, d_q, ln)
    z = ~hit
    rho = np.where(hit, rho, np.inf)
    if z.any():
        d_pose[z] = 0.0
        d_q[z] = 0.0
        d_phi = np.where(hit, d_phi, 0.0)
    return RayHits(rho, np.where(hit, edge, -1), np.where(hit, lam, np.nan), d_pose, d_phi,
                   d_q, np.where(hit, ln, np.nan))


def ray_cast_model(phi: np.ndarray, pose: np.ndarray, model: PalletModel,
                   margin: float = 0.0, pose_jac: bool = True) -> RayHits:
    """First hit of every beam on the model, with derivatives."""
    edge, _ = first_hits(phi, pose, model, margin)
    return edge_hits(phi, pose, model, edge, pose_jac)


def residual_variance(h: RayHits, sigma_rho: np.ndarray, sigma_phi: np.ndarray,
                      model: PalletModel) -> np.ndarray:
    """σ² of ρ − ρ_model: range noise, bearing noise through the hit geometry and the
    end-point tolerance of the hit edge (eq. 3.9 propagated with eq. 3.5)."""
    qv = model.q_var[:4]  # same tolerance for every block
    return sigma_rho**2 + (h.d_phi * sigma_phi) ** 2 + (h.d_q**2 * qv).sum(axis=1)


def _take(h: RayHits, idx: np.ndarray) -> RayHits:
    """The hits of a subset of the beams (same pose, same edges)."""
    return RayHits(h.rho[idx], h.edge[idx], h.lam[idx], h.d_pose[idx], h.d_phi[idx],
                   h.d_q[idx], h.edge_len[idx])


def footprint_variance(rho_lo: np.ndarray, rho_c: np.ndarray, rho_hi: np.ndarray
                       ) -> np.ndarray:
    """Range variance from the beam footprint: the return comes from somewhere in the cone
    φ ± divergence/2 (a grazing face, a corner, an edge with its mixed pixels), so the range
    is taken uniform over the spread of the model ranges across the cone (spread²/12; on a
    plane this is (∂ρ/∂φ · divergence)²/12). ``rho_lo``/``rho_hi`` are the model's first
    hits at the cone's two sides; inf where part of the cone misses the model: the other
    surface is unknown there and the point cannot be weighted honestly."""
    with np.errstate(invalid="ignore"):  # (max is exact and NaN-propagating in any order)
        spread = np.maximum(np.maximum(np.abs(rho_hi - rho_lo), np.abs(rho_hi - rho_c)),
                            np.abs(rho_lo - rho_c))
    return np.where(np.isfinite(spread), spread**2 / 12.0, np.inf)


class ConeBeams:
    """The bearings of a fixed set of beams with their cone sides (φ, φ − h, φ + h) and
    their cosines and sines, computed once: the ICP casts the same beams at every
    iteration, only the pose changes."""

    def __init__(self, phi: np.ndarray, half: float | np.ndarray) -> None:
        self.phi = phi
        self.n = n = phi.size
        self.cone = not np.all(np.asarray(half) <= 0)
        self.phi3 = phi3 = np.concatenate([phi, phi - half, phi + half]) if self.cone else phi
        c3, s3 = np.cos(phi3), np.sin(phi3)
        self.trig3 = (c3[:, None], s3[:, None])  # for _dense_hits
        self.trig = (c3[:n], s3[:n])  # the centre rays, for edge_hits

    def sub(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """cos φ, sin φ of the centre rays ``idx``."""
        return self.trig[0][idx], self.trig[1][idx]


def cast_with_footprint(phi: np.ndarray, pose: np.ndarray, model: PalletModel,
                        half: float | np.ndarray, margin: float = 0.0, pose_jac: bool = True,
                        beams: ConeBeams | None = None) -> tuple[RayHits, np.ndarray]:
    """First hits of the beams (with derivatives) and their footprint variance, the cone's
    centre and both sides cast in one call (``half``: per beam or one for all; ``beams``:
    the same bearings and ``half`` prepared once, when the caller casts them again)."""
    n = phi.size
    if beams is None:
        beams = ConeBeams(phi, half)
    if not beams.cone:
        edge, _ = first_hits(phi, pose, model, margin, trig=beams.trig3)
        return edge_hits(phi, pose, model, edge, pose_jac, beams.trig), np.zeros(n)
    edge, rr = first_hits(beams.phi3, pose, model, margin, trig=beams.trig3)
    h = edge_hits(phi, pose, model, edge[:n], pose_jac, beams.trig)
    return h, footprint_variance(rr[n:2 * n], h.rho, rr[2 * n:])


@dataclass
class MatchResult:
    pose: np.ndarray
    coupled: np.ndarray  # indices (into the ROI arrays) of the points used at the end
    hits: RayHits
    residual: np.ndarray  # ρ − ρ_model of the coupled points
    variance: np.ndarray  # their σ²
    iterations: int
    success: bool
    footprint_var: np.ndarray  # beam-footprint part of ``variance``
    silhouettes: Silhouettes = field(default_factory=lambda: EMPTY)  # last LM run's
    # centre-ray hits (no pose Jacobian) of *every* beam at exactly ``pose``, when the ICP's
    # last cast was there (it usually is: the loop stops on a repeated association), so
    # that the caller's must-explain test need not cast the same rays again
    all_hits: RayHits | None = None


class _EdgeRange:
    """ρ of each beam's intersection with its (fixed) edge and ∂ρ/∂pose: the lean path
    evaluated at every LM step (``edge_hits``' pallet-frame algebra). The edge constants
    and beam directions depend only on the association, so they are gathered once per LM
    run, not at every evaluation (``trig``: cos φ, sin φ if the caller has them)."""

    def __init__(self, phi: np.ndarray, model: PalletModel, edge: np.ndarray,
                 trig: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        self.dpx, self.dpy, self.n0 = np.take(_edge_rows(model)[4:7], edge, axis=1)
        self.cu, self.su = (np.cos(phi), np.sin(phi)) if trig is None else trig

    def rows(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """ρ (n,) and ∂ρ/∂[x, y, θ] as (3, n) rows: the layout MINPACK takes with
        ``col_deriv`` (no transposed copy per evaluation)."""
        c, s = np.cos(pose[2]), np.sin(pose[2])
        dpx, dpy = self.dpx, self.dpy
        dx, dy = c * dpx - s * dpy, s * dpx + c * dpy  # edge direction, laser frame
        cu, su = self.cu, self.su
        D = cu * dy - su * dx
        D = np.where(np.abs(D) > 1e-12, D, 1e-12)
        iD = 1.0 / D
        x, y = pose[0], pose[1]
        rho = (self.n0 + x * dy - y * dx) * iD  # (a × b + t × d) / (u × d), eq. 3.12
        J = np.empty((3, rho.size))
        np.multiply(dy, iD, out=J[0])
        np.multiply(-dx, iD, out=J[1])
        J[2] = (x * dx + y * dy - rho * (cu * dx + su * dy)) * iD
        return rho, J

    def __call__(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """ρ (n,) and ∂ρ/∂pose (n, 3)."""
        rho, J = self.rows(pose)
        return rho, J.T


def edge_range(phi: np.ndarray, pose: np.ndarray, model: PalletModel, edge: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """ρ of each beam's intersection with its (hit) edge and ∂ρ/∂pose only: the lean path
    used inside LM (same algebra as ``edge_hits``)."""
    return _EdgeRange(phi, model, edge)(pose)


_LM_DIAG = 1.0 / np.array([0.05, 0.05, 0.05])  # least_squares' x_scale
_ANCHORS: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}


def _anchor_weights(anchor: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """1/σ of the anchor and its diagonal Jacobian (cached: the same for every LM run)."""
    if anchor is None:
        return np.zeros(3), np.zeros((3, 3))
    a = np.asarray(anchor, dtype=float)
    key = a.tobytes()
    hit = _ANCHORS.get(key)
    if hit is None:
        w = 1.0 / a
        hit = (w, np.diag(w))
        for v in hit:
            v.setflags(write=False)
        if len(_ANCHORS) > 16:
            _ANCHORS.clear()
        _ANCHORS[key] = hit
    return hit


def _lm(rho: np.ndarray, phi: np.ndarray, sd: np.ndarray, edge: np.ndarray,
        pose: np.ndarray, model: PalletModel, anchor: np.ndarray | None = None,
        sil: Silhouettes = EMPTY, tol: float = 1e-6,
        trig: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, int, bool]:
    """LM on the Mahalanobis residuals (eq. 3.13) for a fixed association; the residual
    σ are those of the current ICP iteration (re-weighted between iterations). The
    analytic Jacobian (eq. 3.12 differentiated) is passed to MINPACK's lmder; residuals and
    Jacobian share one evaluation per pose (LM asks for both at the same points).
    ``tol``: xtol and ftol; ``trig``: cos φ, sin φ of the beams if the caller has them."""
    p_sil = corner_points(model, sil.block, sil.sign)
    er = _EdgeRange(phi, model, edge, trig)
    n, m = rho.size, len(sil)
    k = n + m + (0 if anchor is None else 3)
    x0 = pose.copy()
    w_anchor, J_anchor = _anchor_weights(anchor)
    sd_sil = np.sqrt(sil.var)
    state: list = [None, None, None, None, None]  # x (as a list), ρ, J (3, n), φ_c, J_c

    def ev(x: np.ndarray) -> None:
        key = x.tolist()
        if state[0] != key:
            r, J = er.rows(x)
            pc, Jc = corner_bearing_pose(x, p_sil) if m else (None, None)
            state[:] = [key, r, J, pc, Jc]

    def fun(x: np.ndarray) -> np.ndarray:
        ev(x)
        out = np.empty(k)
        np.subtract(rho, state[1], out=out[:n])
        out[:n] /= sd
        if m:
            # wrap_angle inlined (same formula): this runs at every LM evaluation
            out[n:n + m] = (np.pi - np.mod(np.pi - (sil.phi_obs - state[3]), 2.0 * np.pi)) \
                / sd_sil
        if anchor is not None:  # a weak pull to the run's start: no drift along a
            out[n + m:] = (x - x0) * w_anchor  # direction the points do not observe
        return out

    def jac(x: np.ndarray) -> np.ndarray:  # ∂r/∂x as (3, k) rows: lmder's col_deriv
        ev(x)
        out = np.empty((3, k))
        np.negative(state[2], out=out[:, :n])
        out[:, :n] /= sd
        if m:
            np.negative(state[4].T, out=out[:, n:n + m])
            out[:, n:n + m] /= sd_sil
        if anchor is not None:
            out[:, n + m:] = J_anchor  # diagonal: its own transpose
        return out

    # MINPACK's lmder (Levenberg–Marquardt) — the very call least_squares(method="lm",
    # x_scale=0.05, gtol=1e-8) makes, bit for bit, without its per-evaluation wrappers,
    # which cost more than the solver on these 3-parameter problems (see laser_method.md).
    # Called as leastsq calls it, without leastsq's own extras: its input checks evaluate
    # fun and jac once more at x0 and, with full_output, it inverts the final R for a
    # cov_x nobody here reads. Same arguments, same MINPACK run, same answers.
    if _lmder is not None:
        x, info, ier = _lmder(fun, jac, np.array(pose, dtype=float), (), 1, 1, tol, tol,
                              1e-8, 30, 100.0, _LM_DIAG)
    else:  # pragma: no cover
        x, _, info, _, ier = leastsq(fun, pose, Dfun=jac, full_output=True, col_deriv=True,
                                     ftol=tol, xtol=tol, gtol=1e-8, maxfev=30, factor=100.0,
                                     diag=_LM_DIAG)
    return np.asarray(x, dtype=float), int(info["nfev"]), bool(ier in (1, 2, 3, 4))


def match(rho: np.ndarray, phi: np.ndarray, sigma_rho: np.ndarray, sigma_phi: np.ndarray,
          pose0: np.ndarray, model: PalletModel, gate: float, outlier_sigma: float,
          max_iter: int, margin: float = 0.0, min_grazing_deg: float = 0.0,
          corner: float = 0.0, half_divergence: float | np.ndarray = 0.0,
          anchor: np.ndarray | None = None,
          silhouettes: Callable[[np.ndarray], Silhouettes] | None = None,
          lm_tol: float = 1e-6, settle: int = 0) -> MatchResult:
    """ICP-like loop: associate every beam with the edge it hits, keep the points within
    ``gate`` metres (thesis: 20 cm) and, after the first pass, within ``outlier_sigma``
    Mahalanobis distance; LM; repeat until the coupled set and association settle.
    Hits flatter than ``min_grazing_deg`` are left out: there the range is so nonlinear in
    the pose (and the beam footprint so smeared) that first-order weights would lie.
    With ``half_divergence`` every point also carries its beam-footprint variance
    (``footprint_variance``); a beam whose cone leaves the model is not coupled.
    ``anchor`` (σ of x, y, θ) pulls each LM run weakly to its start pose so that it
    cannot drift along a direction the coupled points do not observe (a frontal face:
    three collinear segments say nothing about a shift along them); at the ICP's fixed
    point the pull is zero. ``silhouettes`` gives the face blocks' silhouette bearings
    at a pose (``silhouette.observe``): they observe that shift and join the LM.
    ``lm_tol`` is each LM run's xtol/ftol: the ICP re-associates and re-solves anyway,
    so the inner runs need not converge far below the measurement noise. ``settle``: the
    ICP also stops when at most this many beams changed their association (coupled or
    not, or edge) since the last LM run (0: only when the association repeats)."""
    cot_max = 1.0 / np.tan(np.deg2rad(min_grazing_deg)) if min_grazing_deg > 0 else np.inf
    pose = np.asarray(pose0, dtype=float).copy()
    total, success = 0, True
    sel = np.zeros(0, dtype=int)
    edge_sel = sel
    sil = EMPTY
    seen: set[tuple[bytes, bytes]] = set()
    prev_ok, prev_edge = np.zeros(phi.size, dtype=bool), np.full(phi.size, -1)
    beams = ConeBeams(phi, half_divergence)  # the same beams at every iteration
    h_pose = None
    for it in range(max_iter):
        h, fpv = cast_with_footprint(phi, pose, model, half_divergence, margin, pose_jac=False,
                                     beams=beams)
        h_pose = pose
        res = rho - h.rho
        ok = np.isfinite(res) & (np.abs(res) <= gate)
        with np.errstate(invalid="ignore"):
            if np.isfinite(cot_max):  # (inf: every hit passes, and misses fail above)
                ok &= np.abs(h.d_phi) <= cot_max * np.where(np.isfinite(h.rho), h.rho, 0.0)
            # near a corner the real (worn) block may put the beam on the other face
            ok &= np.minimum(h.lam, 1.0 - h.lam) * h.edge_len >= corner
        ok &= np.isfinite(fpv)
        if it > 0:
            sd_all = np.sqrt(residual_variance(h, sigma_rho, sigma_phi, model) + fpv)
            ok &= np.abs(res) <= outlier_sigma * sd_all
        new = np.nonzero(ok)[0]
        key = (new.tobytes(), h.edge[new].tobytes())
        if key in seen:  # settled, or cycling between associations already solved
            break
        if it > 0 and settle > 0:  # settled up to a few beams: one more LM run would move
            changed = np.count_nonzero((ok != prev_ok) | (ok & (h.edge != prev_edge)))
            if changed <= settle:  # the pose by a fraction of its σ only
                break
        prev_ok, prev_edge = ok, h.edge
        seen.add(key)
        sel, edge_sel = new, h.edge[new]
        if sel.size < 4:
            return MatchResult(pose, sel, edge_hits(phi[sel], pose, model, edge_sel,
                                                    trig=beams.sub(sel)),
                               np.zeros(0), np.zeros(0), total, False, np.zeros(0), EMPTY,
                               h if margin == 0.0 else None)
        fp_sel = fpv[sel]
        if it > 0:  # the same σ as the outlier test's (elementwise), not recomputed
            sd = sd_all[sel]
        else:
            sd = np.sqrt(residual_variance(_take(h, sel), sigma_rho[sel], sigma_phi[sel],
                                           model) + fp_sel)
        sil = EMPTY if silhouettes is None else silhouettes(pose)
        pose, nfev, success = _lm(rho[sel], phi[sel], sd, edge_sel, pose, model, anchor, sil,
                                   lm_tol, beams.sub(sel))
        total += nfev
    hs = edge_hits(phi[sel], pose, model, edge_sel, trig=beams.sub(sel))
    res = rho[sel] - hs.rho
    var = residual_variance(hs, sigma_rho[sel], sigma_phi[sel], model) + fp_sel
    last = h if h_pose is pose and margin == 0.0 else None  # cast at the returned pose
    return MatchResult(pose, sel, hs, res, var, total, success, fp_sel, sil, last)
