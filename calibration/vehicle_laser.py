"""Vehicle–laser extrinsics [x, y, θ] by polygon closure (thesis §4.3, eq. 4.5–4.12).

The vehicle's motion between stops comes from odometry (eq. 4.1–4.4, with the joint
covariance of all stops, since drift correlates them) or from a global localisation; the
laser's motion from scan matching and a pose graph (Algorithm 3). For every pair of stops
the two chains V_ij·X and X·L_ij must close (eq. 4.9–4.11); Levenberg–Marquardt minimises
the Mahalanobis-weighted openings (eq. 4.12). Because all pairs share the same stops, the
residuals are correlated; the covariance of X therefore comes from Censi's formula
C_X = H⁻¹ (∂²J/∂X∂z) Σ_z (∂²J/∂X∂z)ᵀ H⁻¹ with the full joint covariance Σ_z of the stops.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from calibration._blas import single_blas_thread
from calibration.datasets import VehicleLaserDataset
from calibration.scanmatch import Edge, match_scans, optimise_pose_graph, relative, scan_points
from forksight.errors import InputError
from forksight.geometry import Pose2, compose2_jacobians, inverse2_jacobian, wrap_angle
from forksight.uncertainty import numerical_jacobian


@dataclass
class VehicleLaserCalibration:
    vehicle_T_laser: np.ndarray  # [x, y, θ]
    cov: np.ndarray  # 3×3 (Censi)
    vehicle_poses: np.ndarray  # (n, 3) stops used
    vehicle_cov: np.ndarray  # (3n, 3n)
    laser_poses: np.ndarray  # (n, 3) from the pose graph, laser-0 frame
    laser_cov: np.ndarray  # (3n, 3n)
    edges: list[Edge]
    residual_chi2: float
    pairs: int
    info: dict = field(default_factory=dict)

    def summary(self) -> dict:
        s = np.sqrt(np.diag(self.cov))
        return {
            "vehicle_T_laser": [round(float(v), 6) for v in self.vehicle_T_laser],
            "sigma": [round(float(v), 6) for v in s],
            "stops": int(len(self.vehicle_poses)),
            "scan_edges": len(self.edges),
            "pairs": self.pairs,
            "closure_chi2_per_pair": round(self.residual_chi2, 3),
            **self.info,
        }


# --------------------------------------------------------------------------- closure residual


def closure_residual(x: np.ndarray, v_ij: np.ndarray, l_ij: np.ndarray) -> np.ndarray:
    """Opening of one polygon (eq. 4.9–4.11): ΔH = (H_VV·H_VL)⁻¹ (H_VL·H_LL) as [x, y, θ]."""
    X, V, L = Pose2.from_array(x), Pose2.from_array(v_ij), Pose2.from_array(l_ij)
    a = V.compose(X)  # eq. 4.9, H_c1
    b = X.compose(L)  # eq. 4.9, H_c2
    d = a.inverse().compose(b).as_array()  # eq. 4.10
    d[2] = wrap_angle(d[2])
    return d


def closure_jacobians(
    x: np.ndarray, v_ij: np.ndarray, l_ij: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Analytic ∂Δ/∂X, ∂Δ/∂V_ij, ∂Δ/∂L_ij (3×3 each) of :func:`closure_residual`."""
    X, V, L = Pose2.from_array(x), Pose2.from_array(v_ij), Pose2.from_array(l_ij)
    a = V.compose(X)
    b = X.compose(L)
    ia = a.inverse()
    j_ia, j_b = compose2_jacobians(ia, b)
    d_a = j_ia @ inverse2_jacobian(a)
    jv_a, jx_a = compose2_jacobians(V, X)
    jx_b, jl_b = compose2_jacobians(X, L)
    return d_a @ jx_a + j_b @ jx_b, d_a @ jv_a, j_b @ jl_b


def _pair_terms(poses: np.ndarray, i: int, j: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rel, ja, jb = relative(poses[i], poses[j])
    return rel, ja, jb


def solve_closure(
    V: np.ndarray,
    CV: np.ndarray,
    L: np.ndarray,
    CL: np.ndarray,
    x0: np.ndarray | None = None,
    pairs: list[tuple[int, int]] | None = None,
) -> tuple[np.ndarray, np.ndarray, float, int]:
    """LM on the Mahalanobis-weighted polygon openings, then Censi's covariance.

    V, L: (n, 3) stop poses of vehicle and laser; CV, CL: their (3n, 3n) joint covariances.
    """
    n = len(V)
    pairs = pairs or [(i, j) for i in range(n) for j in range(i + 1, n)]
    x0 = np.zeros(3) if x0 is None else np.asarray(x0, dtype=float)
    rel_v, rel_l, Jz = [], [], []
    for i, j in pairs:
        rv, va, vb = _pair_terms(V, i, j)
        rl, la, lb = _pair_terms(L, i, j)
        # ∂(V_ij, L_ij)/∂z, z = [V (3n), L (3n)]
        G = np.zeros((6, 6 * n))
        G[:3, 3 * i : 3 * i + 3] = va
        G[:3, 3 * j : 3 * j + 3] = vb
        G[3:, 3 * n + 3 * i : 3 * n + 3 * i + 3] = la
        G[3:, 3 * n + 3 * j : 3 * n + 3 * j + 3] = lb
        rel_v.append(rv)
        rel_l.append(rl)
        Jz.append(G)
    Sz = np.zeros((6 * n, 6 * n))
    Sz[: 3 * n, : 3 * n] = CV
    Sz[3 * n :, 3 * n :] = CL

    def weights(x: np.ndarray) -> list[np.ndarray]:
        out = []
        for rv, rl, G in zip(rel_v, rel_l, Jz, strict=True):
            _, jv, jl = closure_jacobians(x, rv, rl)
            Jm = np.hstack([jv, jl]) @ G
            C = Jm @ Sz @ Jm.T + 1e-14 * np.eye(3)  # eq. 4.12 weight: (C_V + C_L) propagated
            out.append(np.linalg.cholesky(np.linalg.inv(C)).T)
        return out

    x = x0.copy()
    for _ in range(2):  # weights depend (weakly) on X: evaluate, solve, re-evaluate
        Us = weights(x)

        def fun(p: np.ndarray, Us=Us) -> np.ndarray:
            return np.concatenate(
                [
                    U @ closure_residual(p, rv, rl)
                    for U, rv, rl in zip(Us, rel_v, rel_l, strict=True)
                ]
            )

        def jac(p: np.ndarray, Us=Us) -> np.ndarray:
            return np.vstack(
                [
                    U @ closure_jacobians(p, rv, rl)[0]
                    for U, rv, rl in zip(Us, rel_v, rel_l, strict=True)
                ]
            )

        sol = least_squares(fun, x, jac=jac, method="lm", xtol=1e-14, ftol=1e-14)
        x = sol.x
        x[2] = wrap_angle(x[2])
    Us = weights(x)
    H = np.zeros((3, 3))
    B = np.zeros((3, 6 * n))
    chi2 = 0.0
    for U, rv, rl, G in zip(Us, rel_v, rel_l, Jz, strict=True):
        jx, jv, jl = closure_jacobians(x, rv, rl)
        W = U.T @ U
        H += jx.T @ W @ jx  # ½ ∂²J/∂X² (Gauss–Newton)
        B += jx.T @ W @ np.hstack([jv, jl]) @ G  # ½ ∂²J/∂X∂z
        r = closure_residual(x, rv, rl)
        chi2 += float(r @ W @ r)
    Hi = np.linalg.inv(H)
    cov = Hi @ B @ Sz @ B.T @ Hi  # Censi (2007)
    return x, 0.5 * (cov + cov.T), chi2 / len(pairs), len(pairs)


# --------------------------------------------------------------------------- pipeline


def vehicle_stops(ds: VehicleLaserDataset) -> tuple[np.ndarray, np.ndarray]:
    """Stop poses and their joint covariance (3n, 3n)."""
    n = len(ds.stops)
    if ds.source == "odometry":
        assert ds.odometry is not None and ds.ticks is not None and ds.stop_samples is not None
        poses, _, joint = ds.odometry.integrate(
            ds.ticks[:, 0], ds.ticks[:, 1], keep=ds.stop_samples
        )
        V = poses[ds.stop_samples]
        # the reported stops must be the same odometry (else the ticks belong to another run)
        v0 = Pose2.from_array(V[0])
        rel = np.array([v0.between(Pose2.from_array(p)).as_array() for p in V])
        rep0 = Pose2.from_array(ds.stops[0])
        rep = np.array([rep0.between(Pose2.from_array(p)).as_array() for p in ds.stops])
        dev = np.abs(rel - rep)
        dev[:, 2] = np.abs(wrap_angle(dev[:, 2]))
        if dev[:, :2].max() > 0.05 or dev[:, 2].max() > np.deg2rad(1.0):
            raise InputError(
                "vehicle-laser dataset: stops.csv does not match the odometry "
                f"integrated from the ticks (max {dev[:, :2].max():.3f} m)"
            )
        return V, joint
    sig = np.asarray(ds.localization_sigma, dtype=float)
    return ds.stops.copy(), np.kron(np.eye(n), np.diag(sig**2))


def match_all(
    ds: VehicleLaserDataset, V: np.ndarray, guess: np.ndarray, window: int = 3
) -> list[Edge]:
    """Algorithm 3, first half: pairwise ICP for stops up to ``window`` apart."""
    sr = ds.laser.range_sigma
    sb = np.deg2rad(ds.laser.bearing_sigma_deg)
    sp = [scan_points(s, sr, sb) for s in ds.scans]
    n = len(sp)
    Xg = Pose2.from_array(guess)
    edges: list[Edge] = []
    for i in range(n):
        for j in range(i + 1, min(n, i + window + 1)):
            vij = Pose2.from_array(V[i]).between(Pose2.from_array(V[j]))
            g = Xg.inverse().compose(vij).compose(Xg)  # laser motion predicted by the odometry
            m = match_scans(sp[i], sp[j], g)
            if m.ok:
                edges.append(Edge(i, j, m.pose.as_array(), m.cov))
    # a stretch of stops that no match reaches: try longer-range pairs across the gap
    done = {(e.i, e.j) for e in edges}
    for span in range(window + 1, 2 * window + 3):
        if _connected_edges(n, edges):
            break
        for i in range(n - span):
            j = i + span
            if (i, j) in done:
                continue
            vij = Pose2.from_array(V[i]).between(Pose2.from_array(V[j]))
            m = match_scans(sp[i], sp[j], Xg.inverse().compose(vij).compose(Xg))
            if m.ok:
                edges.append(Edge(i, j, m.pose.as_array(), m.cov))
    return edges


def laser_motion(n: int, edges: list[Edge]) -> tuple[np.ndarray, np.ndarray, list[Edge]]:
    """Algorithm 3, second half: the pose graph over all matches (node 0 = origin).

    Overlapping matches reuse the same scans (with a window of 3 each scan enters up to 6),
    so their errors are correlated and the graph's information matrix counts the scan noise
    E/(n−1) times over; the joint covariance is scaled back by that factor (a uniform scale
    leaves the optimum unchanged). Measured on simulated runs: without it the consecutive
    laser motions had a mean NEES of ≈ 6 for 3 dof.
    """
    init = _spanning_init(n, edges)
    L, CL, kept = optimise_pose_graph(n, edges, init)
    return L, CL * max(1.0, len(kept) / (n - 1)), kept


def odometry_consistent(
    edges: list[Edge],
    V: np.ndarray,
    CV: np.ndarray,
    x: np.ndarray,
    cx: np.ndarray,
    gate: float = 16.27,
) -> list[Edge]:
    """Matches that agree with the laser motion the odometry predicts, X⁻¹·V_ij·X, within
    their joint uncertainty (χ², 3 dof, 99.9 %). A confident ICP match in a wrong minimum
    (a degenerate view after a large spin) otherwise bends the whole pose graph."""
    chi2: list[float] = []
    for e in edges:

        def pred(p: np.ndarray) -> np.ndarray:
            X = Pose2.from_array(p[6:])
            vij = Pose2.from_array(p[:3]).between(Pose2.from_array(p[3:6]))
            return X.inverse().compose(vij).compose(X).as_array()

        p0 = np.concatenate([V[e.i], V[e.j], x])
        J = numerical_jacobian(pred, p0, 1e-7, angle_outputs=[2])
        idx = [*range(3 * e.i, 3 * e.i + 3), *range(3 * e.j, 3 * e.j + 3)]
        C = np.zeros((9, 9))
        C[:6, :6] = CV[np.ix_(idx, idx)]
        C[6:, 6:] = cx
        r = e.z - pred(p0)
        r[2] = wrap_angle(r[2])
        S = e.cov + J @ C @ J.T
        chi2.append(float(r @ np.linalg.solve(S, r)))
    keep = [e for e, c in zip(edges, chi2, strict=True) if c <= gate]
    # never cut the graph: give back the least inconsistent rejected matches until every
    # stop is reached again (the pose graph's own χ² gate still sees them)
    for k in np.argsort(chi2):
        if _connected_edges(len(V), keep):
            break
        if chi2[k] > gate:
            keep.append(edges[k])
    return keep


def _connected_edges(n: int, edges: list[Edge]) -> bool:
    try:
        _spanning_init(n, edges)
    except InputError:
        return False
    return True


def _spanning_init(n: int, edges: list[Edge]) -> np.ndarray:
    """Initial laser poses by composing matches outward from stop 0 (breadth first); a stop
    that no match reaches means the scans cannot place it."""
    init = np.full((n, 3), np.nan)
    init[0] = 0.0
    todo = [0]
    while todo:
        k = todo.pop(0)
        for e in edges:
            if e.i == k and np.isnan(init[e.j, 0]):
                init[e.j] = Pose2.from_array(init[k]).compose(Pose2.from_array(e.z)).as_array()
                todo.append(e.j)
            elif e.j == k and np.isnan(init[e.i, 0]):
                inv = Pose2.from_array(e.z).inverse()
                init[e.i] = Pose2.from_array(init[k]).compose(inv).as_array()
                todo.append(e.i)
    missing = np.flatnonzero(np.isnan(init[:, 0])).tolist()
    if missing:
        raise InputError(f"vehicle-laser dataset: no scan match reaches stops {missing}")
    return init


@single_blas_thread
def calibrate_vehicle_laser(
    ds: VehicleLaserDataset, guess: np.ndarray | None = None
) -> VehicleLaserCalibration:
    """``guess`` only seeds the ICP prediction (default: laser at the vehicle origin, as the
    thesis starts the closure from the identity)."""
    g = np.zeros(3) if guess is None else np.asarray(guess, dtype=float)
    V, CV = vehicle_stops(ds)
    n = len(V)
    raw = match_all(ds, V, g)
    L, CL, edges = laser_motion(n, raw)
    x, cov, chi2, npairs = solve_closure(V, CV, L, CL, x0=np.zeros(3))
    # second pass: drop matches the odometry contradicts, with X from the first pass
    # (its covariance inflated by the first pass's excess closure χ², which bad matches raise)
    good = odometry_consistent(raw, V, CV, x, cov * max(1.0, chi2 / 3.0))
    info = {"source": ds.source, "matches": len(raw), "matches_rejected": len(raw) - len(good)}
    if len(good) < len(raw):
        L, CL, edges = laser_motion(n, good)
        x, cov, chi2, npairs = solve_closure(V, CV, L, CL, x0=np.zeros(3))
    return VehicleLaserCalibration(x, cov, V, CV, L, CL, edges, chi2, npairs, info)
