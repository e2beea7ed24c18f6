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
from scipy.optimize import least_squares

from forksight.geometry import wrap_angle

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


def first_hits(phi: np.ndarray, pose: np.ndarray, model: PalletModel,
               margin: float = 0.0, ends: tuple[np.ndarray, np.ndarray] | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """(edge, ρ) of the first model edge facing the scanner that each beam crosses.

    Beam u(φ) meets edge A→B at ρ = (A × B) / (u × (B − A)) with hit parameter
    λ = (A × u) / (u × (B − A)) (eq. 3.11–3.12 in vector form); ``margin`` (m) extends
    every edge at both ends.
    """
    R = _rot(pose[2])
    a_p, b_p = model.ends if ends is None else ends
    A = a_p @ R.T + pose[:2]
    B = b_p @ R.T + pose[:2]
    nl = model.normal @ R.T
    ev = np.nonzero((nl * (A + B)).sum(axis=1) < 0)[0]  # outward normal faces the origin
    A, B = A[ev], B[ev]
    d = B - A
    ln = np.hypot(d[:, 0], d[:, 1])
    cu, su = np.cos(phi)[:, None], np.sin(phi)[:, None]
    D = cu * d[None, :, 1] - su * d[None, :, 0]  # (n, E)
    N = A[:, 0] * B[:, 1] - A[:, 1] * B[:, 0]
    Au = A[None, :, 0] * su - A[None, :, 1] * cu
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = N[None, :] / D
        lam = Au / D
    m = margin / ln[None, :]
    rho = np.where((np.abs(D) > 1e-9) & (lam >= -m) & (lam <= 1.0 + m) & (rho > 0), rho, np.inf)
    k = np.argmin(rho, axis=1)
    rr = rho[np.arange(len(phi)), k]
    hit = np.isfinite(rr)
    return np.where(hit, ev[k], -1), rr


def edge_hits(phi: np.ndarray, pose: np.ndarray, model: PalletModel,
              edge: np.ndarray) -> RayHits:
    """Range of each beam's intersection with its given edge and its derivatives with
    respect to the pose, the bearing and the edge's block tolerance parameters
    (eq. 3.12 differentiated; the Jacobians feed eq. 3.5 and eq. 3.14). Written on
    coordinate columns: this runs inside every LM evaluation."""
    hit = edge >= 0
    e = np.where(hit, edge, 0)
    c, s = np.cos(pose[2]), np.sin(pose[2])
    a_p, b_p = model.ends
    ax_p, ay_p, bx_p, by_p = a_p[e, 0], a_p[e, 1], b_p[e, 0], b_p[e, 1]
    rax, ray = c * ax_p - s * ay_p, s * ax_p + c * ay_p  # rotated, relative to t
    rbx, rby = c * bx_p - s * by_p, s * bx_p + c * by_p
    ax, ay, bx, by = rax + pose[0], ray + pose[1], rbx + pose[0], rby + pose[1]
    ux, uy = np.cos(phi), np.sin(phi)
    dx, dy = bx - ax, by - ay
    D = ux * dy - uy * dx
    D = np.where(hit & (np.abs(D) > 1e-12), D, 1e-12)
    rho = (ax * by - ay * bx) / D
    lam = (ax * uy - ay * ux) / D
    # ∂N/∂A = (B_y, −B_x), ∂N/∂B = (−A_y, A_x), ∂D/∂A = (u_y, −u_x) = −∂D/∂B
    gax, gay = (by - rho * uy) / D, (-bx + rho * ux) / D
    gbx, gby = (-ay + rho * uy) / D, (ax - rho * ux) / D
    d_phi = rho * (ux * dx + uy * dy) / D  # ∂D/∂φ = −u·d
    d_th = -gax * ray + gay * rax - gbx * rby + gby * rbx
    d_pose = np.column_stack([gax + gbx, gay + gby, d_th])
    # gradients w.r.t. the pallet-frame end points (Rᵀ g), then ∂end/∂[cx, cy, depth, width]
    pax, pay = c * gax + s * gay, -s * gax + c * gay
    pbx, pby = c * gbx + s * gby, -s * gbx + c * gby
    sa, sb = model.sign_a[e], model.sign_b[e]
    d_q = np.column_stack([pax + pbx, pay + pby, 0.5 * (pax * sa[:, 0] + pbx * sb[:, 0]),
                           0.5 * (pay * sa[:, 1] + pby * sb[:, 1])])
    z = ~hit
    rho = np.where(hit, rho, np.inf)
    if z.any():
        d_pose[z] = 0.0
        d_q[z] = 0.0
        d_phi = np.where(hit, d_phi, 0.0)
    return RayHits(rho, np.where(hit, edge, -1), np.where(hit, lam, np.nan), d_pose, d_phi,
                   d_q, np.where(hit, np.hypot(dx, dy), np.nan))


def ray_cast_model(phi: np.ndarray, pose: np.ndarray, model: PalletModel,
                   margin: float = 0.0) -> RayHits:
    """First hit of every beam on the model, with derivatives."""
    edge, _ = first_hits(phi, pose, model, margin)
    return edge_hits(phi, pose, model, edge)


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
    with np.errstate(invalid="ignore"):
        spread = np.maximum.reduce([np.abs(rho_hi - rho_lo), np.abs(rho_hi - rho_c),
                                    np.abs(rho_lo - rho_c)])
    return np.where(np.isfinite(spread), spread**2 / 12.0, np.inf)


def cast_with_footprint(phi: np.ndarray, pose: np.ndarray, model: PalletModel,
                        half: float | np.ndarray, margin: float = 0.0
                        ) -> tuple[RayHits, np.ndarray]:
    """First hits of the beams (with derivatives) and their footprint variance, the cone's
    centre and both sides cast in one call (``half``: per beam or one for all)."""
    n = phi.size
    if np.all(np.asarray(half) <= 0):
        return ray_cast_model(phi, pose, model, margin), np.zeros(n)
    edge, rr = first_hits(np.concatenate([phi, phi - half, phi + half]), pose, model, margin)
    h = edge_hits(phi, pose, model, edge[:n])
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


def edge_range(phi: np.ndarray, pose: np.ndarray, model: PalletModel, edge: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """ρ of each beam's intersection with its (hit) edge and ∂ρ/∂pose only: the lean path
    used inside LM (same algebra as ``edge_hits``)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    a_p, b_p = model.ends
    ax_p, ay_p, bx_p, by_p = a_p[edge, 0], a_p[edge, 1], b_p[edge, 0], b_p[edge, 1]
    rax, ray = c * ax_p - s * ay_p, s * ax_p + c * ay_p
    rbx, rby = c * bx_p - s * by_p, s * bx_p + c * by_p
    ax, ay, bx, by = rax + pose[0], ray + pose[1], rbx + pose[0], rby + pose[1]
    ux, uy = np.cos(phi), np.sin(phi)
    D = ux * (by - ay) - uy * (bx - ax)
    D = np.where(np.abs(D) > 1e-12, D, 1e-12)
    rho = (ax * by - ay * bx) / D
    gax, gay = (by - rho * uy) / D, (-bx + rho * ux) / D
    gbx, gby = (-ay + rho * uy) / D, (ax - rho * ux) / D
    d_th = -gax * ray + gay * rax - gbx * rby + gby * rbx
    return rho, np.column_stack([gax + gbx, gay + gby, d_th])


def _lm(rho: np.ndarray, phi: np.ndarray, sd: np.ndarray, edge: np.ndarray,
        pose: np.ndarray, model: PalletModel, anchor: np.ndarray | None = None,
        sil: Silhouettes = EMPTY) -> tuple[np.ndarray, int, bool]:
    """LM on the Mahalanobis residuals (eq. 3.13) for a fixed association; the residual
    σ are those of the current ICP iteration (re-weighted between iterations)."""
    cache: dict[str, object] = {}
    p_sil = corner_points(model, sil.block, sil.sign)

    def ev(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        if cache.get("x") is None or not np.array_equal(cache["x"], x):
            r, J = edge_range(phi, x, model, edge)
            pc, Jc = corner_bearing_pose(x, p_sil)
            cache.update(x=x.copy(), r=r, J=J, pc=pc, Jc=Jc)
        return cache["r"], cache["J"], cache["pc"], cache["Jc"]  # type: ignore[return-value]

    x0 = pose.copy()
    w_anchor = np.zeros(3) if anchor is None else 1.0 / np.asarray(anchor)
    sd_sil = np.sqrt(sil.var)

    def fun(x: np.ndarray) -> np.ndarray:
        parts = [(rho - ev(x)[0]) / sd]
        if len(sil):
            parts.append(wrap_angle(sil.phi_obs - ev(x)[2]) / sd_sil)
        if anchor is not None:  # a weak pull to the run's start: no drift along a
            parts.append((x - x0) * w_anchor)  # direction the points do not observe
        return np.concatenate(parts)

    def jac(x: np.ndarray) -> np.ndarray:
        parts = [-ev(x)[1] / sd[:, None]]
        if len(sil):
            parts.append(-ev(x)[3] / sd_sil[:, None])
        if anchor is not None:
            parts.append(np.diag(w_anchor))
        return np.vstack(parts)

    sol = least_squares(fun, pose, jac=jac, method="lm", xtol=1e-6, ftol=1e-6,
                        x_scale=np.array([0.05, 0.05, 0.05]), max_nfev=30)
    return sol.x, int(sol.nfev), bool(sol.status > 0)


def match(rho: np.ndarray, phi: np.ndarray, sigma_rho: np.ndarray, sigma_phi: np.ndarray,
          pose0: np.ndarray, model: PalletModel, gate: float, outlier_sigma: float,
          max_iter: int, margin: float = 0.0, min_grazing_deg: float = 0.0,
          corner: float = 0.0, half_divergence: float | np.ndarray = 0.0,
          anchor: np.ndarray | None = None,
          silhouettes: Callable[[np.ndarray], Silhouettes] | None = None) -> MatchResult:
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
    at a pose (``silhouette.observe``): they observe that shift and join the LM."""
    cot_max = 1.0 / np.tan(np.deg2rad(min_grazing_deg)) if min_grazing_deg > 0 else np.inf
    pose = np.asarray(pose0, dtype=float).copy()
    total, success = 0, True
    sel = np.zeros(0, dtype=int)
    edge_sel = sel
    sil = EMPTY
    seen: set[tuple[bytes, bytes]] = set()
    for it in range(max_iter):
        h, fpv = cast_with_footprint(phi, pose, model, half_divergence, margin)
        res = rho - h.rho
        ok = np.isfinite(res) & (np.abs(res) <= gate)
        with np.errstate(invalid="ignore"):
            ok &= np.abs(h.d_phi) <= cot_max * np.where(np.isfinite(h.rho), h.rho, 0.0)
            # near a corner the real (worn) block may put the beam on the other face
            ok &= np.minimum(h.lam, 1.0 - h.lam) * np.nan_to_num(h.edge_len) >= corner
        ok &= np.isfinite(fpv)
        if it > 0:
            sd = np.sqrt(residual_variance(h, sigma_rho, sigma_phi, model) + fpv)
            ok &= np.abs(res) <= outlier_sigma * sd
        new = np.nonzero(ok)[0]
        key = (new.tobytes(), h.edge[new].tobytes())
        if key in seen:  # settled, or cycling between associations already solved
            break
        seen.add(key)
        sel, edge_sel = new, h.edge[new]
        if sel.size < 4:
            return MatchResult(pose, sel, edge_hits(phi[sel], pose, model, edge_sel),
                               np.zeros(0), np.zeros(0), total, False, np.zeros(0), EMPTY)
        fp_sel = fpv[sel]
        sd = np.sqrt(residual_variance(_take(h, sel), sigma_rho[sel], sigma_phi[sel], model)
                     + fp_sel)
        sil = EMPTY if silhouettes is None else silhouettes(pose)
        pose, nfev, success = _lm(rho[sel], phi[sel], sd, edge_sel, pose, model, anchor, sil)
        total += nfev
    hs = edge_hits(phi[sel], pose, model, edge_sel)
    res = rho[sel] - hs.rho
    var = residual_variance(hs, sigma_rho[sel], sigma_phi[sel], model) + fp_sel
    return MatchResult(pose, sel, hs, res, var, total, success, fp_sel, sil)
