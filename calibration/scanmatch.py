"""Laser motion from scans (thesis Algorithm 3): ICP point-to-point for a robust start,
point-to-line ICP for accuracy, both on a ``cKDTree``; then a small pose graph over all
overlapping scan pairs. The covariance of each match follows Censi (2007) for
point-to-line with fixed correspondences: C = (Σ JᵢᵀJᵢ/σᵢ²)⁻¹ with σᵢ² the line-normal
component of both points' covariance (eq. 3.4–3.8), inflated by the residual χ²/dof when
the residuals are larger than the noise model says.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial import cKDTree

from forksight.formats import LaserScan
from forksight.geometry import Pose2, compose2_jacobians, inverse2_jacobian, rot2, wrap_angle
from forksight.uncertainty import polar_to_cartesian_cov


@dataclass
class ScanPoints:
    pts: np.ndarray  # (N, 2)
    cov: np.ndarray  # (N, 2, 2)


def scan_points(
    scan: LaserScan, range_sigma: float, bearing_sigma: float, max_range: float = 25.0
) -> ScanPoints:
    ok = scan.valid & (scan.ranges < max_range)
    r = scan.ranges[ok]
    a = scan.angles[ok]
    pts = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
    return ScanPoints(pts, polar_to_cartesian_cov(r, a, range_sigma, bearing_sigma))


@dataclass
class LineMap:
    """Local lines of a reference scan: centroid, unit normal and validity per point."""

    tree: cKDTree
    centroid: np.ndarray
    normal: np.ndarray
    good: np.ndarray
    var_n: np.ndarray  # variance of the line offset along its normal
    var_ang: np.ndarray  # variance of the normal's direction (rad²)


def line_map(ref: ScanPoints, k: int = 15, max_spread: float = 0.4) -> LineMap:
    tree = cKDTree(ref.pts)
    kk = min(k, len(ref.pts))
    d, idx = tree.query(ref.pts, kk)
    nb = ref.pts[idx]  # (N, k, 2)
    c = nb.mean(axis=1)
    X = nb - c[:, None]
    S = np.einsum("nki,nkj->nij", X, X) / kk
    w, V = np.linalg.eigh(S)
    normal = V[:, :, 0]
    # a line, not a corner or a cloud: thin across, and the neighbours are close together
    thin = np.sqrt(np.clip(w[:, 0], 0, None)) < 0.02
    elong = w[:, 1] > 16 * np.clip(w[:, 0], 1e-12, None)
    good = thin & elong & (d[:, -1] < max_spread)
    pv = np.einsum("ni,nij,nj->n", normal, ref.cov, normal)  # point noise across the line
    # The fitted line is an average of k points, but neighbouring matches share it, so over a
    # segment the reference scan carries the information of its points, not k times more:
    # charge each match the full reference point variance (else the covariance is ~2× short).
    var_n = pv
    var_ang = np.zeros_like(pv)
    return LineMap(tree, c, normal, good, var_n, var_ang)


def icp_point_to_point(
    ref: ScanPoints,
    cur: ScanPoints,
    guess: Pose2,
    iters: int = 30,
    gate0: float = 0.6,
    gate1: float = 0.1,
) -> Pose2:
    """Closed-form (Kabsch) ICP with a shrinking gate: robust to a rough initial guess."""
    tree = cKDTree(ref.pts)
    T = guess
    for it in range(iters):
        gate = gate0 + (gate1 - gate0) * min(1.0, it / (0.7 * iters))
        p = T.transform_points(cur.pts)
        d, j = tree.query(p, distance_upper_bound=gate)
        m = np.isfinite(d)
        if m.sum() < 10:
            break
        a = cur.pts[m]
        b = ref.pts[j[m]]
        ca, cb = a.mean(0), b.mean(0)
        H = (a - ca).T @ (b - cb)
        U, _, Vt = np.linalg.svd(H)
        R = Vt.T @ U.T
        if np.linalg.det(R) < 0:
            Vt[1] *= -1
            R = Vt.T @ U.T
        th = float(np.arctan2(R[1, 0], R[0, 0]))
        t = cb - R @ ca
        T = Pose2(float(t[0]), float(t[1]), th)
    return T


@dataclass
class MatchResult:
    pose: Pose2  # ref_T_cur
    cov: np.ndarray  # 3×3
    n: int  # correspondences used
    chi2_dof: float
    ok: bool


def p2l_residuals(x: np.ndarray, pts: np.ndarray, c: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Point-to-line distances nᵢ·(R pᵢ + t − cᵢ) for pose x = [tx, ty, θ]."""
    q = pts @ rot2(x[2]).T + x[:2]
    return np.einsum("ij,ij->i", q - c, n)


def p2l_jacobian(x: np.ndarray, pts: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Analytic ∂e/∂[tx, ty, θ] of :func:`p2l_residuals` (N, 3)."""
    cth, sth = np.cos(x[2]), np.sin(x[2])
    dq = np.stack([-sth * pts[:, 0] - cth * pts[:, 1], cth * pts[:, 0] - sth * pts[:, 1]], axis=1)
    return np.column_stack([n[:, 0], n[:, 1], np.einsum("ij,ij->i", dq, n)])


def icp_point_to_line(
    ref: ScanPoints,
    cur: ScanPoints,
    guess: Pose2,
    lines: LineMap | None = None,
    iters: int = 15,
    gate: float = 0.15,
    min_matches: int = 60,
) -> MatchResult:
    lines = lines or line_map(ref)
    x = guess.as_array()
    m = np.zeros(len(cur.pts), dtype=bool)
    for _ in range(iters):
        p = Pose2.from_array(x).transform_points(cur.pts)
        d, j = lines.tree.query(p, distance_upper_bound=gate)
        m = np.isfinite(d)
        jj = np.where(m, j, 0)
        m &= lines.good[jj]
        if m.sum() < min_matches:
            return MatchResult(Pose2.from_array(x), np.eye(3), int(m.sum()), np.inf, False)
        c, n = lines.centroid[jj[m]], lines.normal[jj[m]]
        var = _match_var(lines, jj[m], x, cur.pts[m], cur.cov[m], c, n)
        e = p2l_residuals(x, cur.pts[m], c, n)
        keep = np.abs(e) < 4 * np.sqrt(var) + 0.01
        J = p2l_jacobian(x, cur.pts[m][keep], n[keep])
        w = 1.0 / var[keep]
        H = J.T @ (J * w[:, None])
        g = J.T @ (w * e[keep])
        dx = -np.linalg.solve(H, g)
        x = x + dx
        x[2] = wrap_angle(x[2])
        if np.linalg.norm(dx[:2]) < 1e-7 and abs(dx[2]) < 1e-8:
            break
    # final association and covariance
    p = Pose2.from_array(x).transform_points(cur.pts)
    d, j = lines.tree.query(p, distance_upper_bound=gate)
    m = np.isfinite(d)
    jj = np.where(m, j, 0)
    m &= lines.good[jj]
    c, n = lines.centroid[jj[m]], lines.normal[jj[m]]
    var = _match_var(lines, jj[m], x, cur.pts[m], cur.cov[m], c, n)
    e = p2l_residuals(x, cur.pts[m], c, n)
    keep = np.abs(e) < 4 * np.sqrt(var)
    J = p2l_jacobian(x, cur.pts[m][keep], n[keep])
    w = 1.0 / var[keep]
    H = J.T @ (J * w[:, None])
    chi2 = float(np.sum(w * e[keep] ** 2) / max(keep.sum() - 3, 1))
    cov = np.linalg.inv(H) * max(1.0, chi2)
    ok = bool(keep.sum() >= min_matches and np.linalg.cond(H) < 1e8)
    return MatchResult(Pose2.from_array(x), 0.5 * (cov + cov.T), int(keep.sum()), chi2, ok)


def _match_var(
    lines: LineMap,
    j: np.ndarray,
    x: np.ndarray,
    pts: np.ndarray,
    cov: np.ndarray,
    c: np.ndarray,
    n: np.ndarray,
) -> np.ndarray:
    """Variance of each point-to-line residual: the point's own noise across the line, the
    line offset noise and the lever arm of the normal-direction noise."""
    R = rot2(x[2])
    nr = n @ R
    q = pts @ R.T + x[:2]
    tang = np.stack([-n[:, 1], n[:, 0]], axis=1)
    s = np.einsum("ij,ij->i", q - c, tang)
    return np.einsum("ni,nij,nj->n", nr, cov, nr) + lines.var_n[j] + s**2 * lines.var_ang[j]


def match_scans(
    ref: ScanPoints, cur: ScanPoints, guess: Pose2, max_dev: tuple[float, float] = (0.3, 0.15)
) -> MatchResult:
    """Algorithm 3 inner loop: point-to-point for robustness, then point-to-line."""
    coarse = icp_point_to_point(ref, cur, guess)
    m = icp_point_to_line(ref, cur, coarse)
    d = m.pose.as_array() - guess.as_array()
    if np.hypot(d[0], d[1]) > max_dev[0] or abs(wrap_angle(d[2])) > max_dev[1]:
        m.ok = False  # converged far from what the odometry allows: a wrong minimum
    return m


# --------------------------------------------------------------------------- pose graph


def relative(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """a⁻¹ ⊕ b and its Jacobians with respect to a and b."""
    pa, pb = Pose2.from_array(a), Pose2.from_array(b)
    ia = pa.inverse()
    j1, j2 = compose2_jacobians(ia, pb)
    return ia.compose(pb).as_array(), j1 @ inverse2_jacobian(pa), j2


def edge_residual(xi: np.ndarray, xj: np.ndarray, z: np.ndarray) -> np.ndarray:
    rel = relative(xi, xj)[0]
    r = rel - z
    r[2] = wrap_angle(r[2])
    return r


@dataclass
class Edge:
    i: int
    j: int
    z: np.ndarray  # measured i_T_j
    cov: np.ndarray


def optimise_pose_graph(
    n: int, edges: list[Edge], init: np.ndarray, gate: float = 16.27
) -> tuple[np.ndarray, np.ndarray, list[Edge]]:
    """Poses (n, 3) with node 0 fixed at the origin, their joint covariance (3n, 3n) and the
    edges kept: a match whose χ² against the graph exceeds ``gate`` (99.9 %, 3 dof) is a
    false ICP minimum and is dropped, as long as the graph stays connected."""
    edges = list(edges)
    for _ in range(5):
        X, cov = _solve_graph(n, edges, init)
        chi = np.array(
            [
                float(
                    edge_residual(X[e.i], X[e.j], e.z)
                    @ np.linalg.solve(e.cov, edge_residual(X[e.i], X[e.j], e.z))
                )
                for e in edges
            ]
        )
        worst = int(np.argmax(chi))
        if chi[worst] <= gate:
            return X, cov, edges
        trial = edges[:worst] + edges[worst + 1 :]
        if not _connected(n, trial):
            return X, cov, edges
        edges = trial
        init = X
    X, cov = _solve_graph(n, edges, init)
    return X, cov, edges


def _connected(n: int, edges: list[Edge]) -> bool:
    seen, todo = {0}, [0]
    adj: dict[int, set[int]] = {k: set() for k in range(n)}
    for e in edges:
        adj[e.i].add(e.j)
        adj[e.j].add(e.i)
    while todo:
        k = todo.pop()
        for m in adj[k] - seen:
            seen.add(m)
            todo.append(m)
    return len(seen) == n


def _solve_graph(n: int, edges: list[Edge], init: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    Ls = [np.linalg.cholesky(np.linalg.inv(e.cov)).T for e in edges]  # whitening: r_w = U r

    def unpack(v: np.ndarray) -> np.ndarray:
        return np.vstack([np.zeros(3), v.reshape(n - 1, 3)])

    def fun(v: np.ndarray) -> np.ndarray:
        X = unpack(v)
        return np.concatenate(
            [U @ edge_residual(X[e.i], X[e.j], e.z) for e, U in zip(edges, Ls, strict=True)]
        )

    def jac(v: np.ndarray) -> np.ndarray:
        X = unpack(v)
        J = np.zeros((3 * len(edges), 3 * n))
        for k, (e, U) in enumerate(zip(edges, Ls, strict=True)):
            _, ja, jb = relative(X[e.i], X[e.j])
            J[3 * k : 3 * k + 3, 3 * e.i : 3 * e.i + 3] += U @ ja
            J[3 * k : 3 * k + 3, 3 * e.j : 3 * e.j + 3] += U @ jb
        return J[:, 3:]

    sol = least_squares(fun, init[1:].ravel(), jac=jac, method="lm", xtol=1e-12, ftol=1e-12)
    J = jac(sol.x)
    cov = np.zeros((3 * n, 3 * n))
    cov[3:, 3:] = np.linalg.inv(J.T @ J)
    return unpack(sol.x), 0.5 * (cov + cov.T)
