"""Laser–camera extrinsics from checkerboard pairs (Zhang & Pless 2004; thesis §4.2).

Each image gives the board plane in the camera frame (solvePnP with the intrinsics); each
scan gives points on that plane in the laser frame. Every laser point must lie on its plane:
n·(camera_T_laser · p) = d. A linear solution of those constraints initialises a
generalised-least-squares refinement whose residual covariance contains the laser noise
(eq. 3.4–3.8) *and* the board-pose uncertainty from PnP (corner noise + intrinsics σ),
which correlates all points of one image — ignoring it would make the 6×6 covariance of
[x, y, z, roll, pitch, yaw] far too optimistic.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.linalg import solve_triangular
from scipy.optimize import least_squares

from calibration._blas import single_blas_thread
from calibration.camera import find_corners, intrinsics_vector
from calibration.datasets import BoardSpec, LaserCameraDataset
from forksight.errors import InputError
from forksight.formats import CameraIntrinsics, LaserScan
from forksight.geometry import Pose3, matrix_to_rpy, rpy_to_matrix, rpy_to_matrix_jacobian
from forksight.uncertainty import polar_to_cartesian_cov

N_INTR = 9  # fx fy cx cy k1 k2 p1 p2 k3 (columns of cv2.projectPoints' jacobian after 6 pose ones)


@dataclass
class BoardView:
    """One pair after the image and scan front-ends."""

    name: str
    rvec: np.ndarray
    tvec: np.ndarray
    J_pose: np.ndarray  # d(corners)/d(rvec, tvec), (2N, 6)
    J_intr: np.ndarray  # d(corners)/d(intrinsics), (2N, 9)
    residual: np.ndarray  # PnP reprojection residuals (2N,)
    beams: np.ndarray  # indices of the scan beams on the board
    rho: np.ndarray
    phi: np.ndarray

    @property
    def points(self) -> np.ndarray:
        return np.stack(
            [self.rho * np.cos(self.phi), self.rho * np.sin(self.phi), np.zeros_like(self.rho)],
            axis=1,
        )


@dataclass
class LaserCameraCalibration:
    laser_T_camera: np.ndarray  # xyzrpy of the camera optical frame in the laser frame
    cov: np.ndarray  # 6×6
    linear_init: np.ndarray
    chi2_dof: float
    n_points: int
    views: list[BoardView]
    per_view_rms_mm: dict[str, float]
    rejected: dict[str, str] = field(default_factory=dict)

    def summary(self) -> dict:
        sig = np.sqrt(np.diag(self.cov))
        return {
            "laser_T_camera": self.laser_T_camera.round(6).tolist(),
            "sigma": sig.round(6).tolist(),
            "chi2_dof": round(self.chi2_dof, 3),
            "points": self.n_points,
            "pairs_used": len(self.views),
            "rejected": self.rejected,
        }


# --------------------------------------------------------------------------- residual model


def plane_residuals(x: np.ndarray, pts: np.ndarray, n: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Signed distance of laser points to their board planes (m).

    x = laser_T_camera [x, y, z, roll, pitch, yaw]; pts (N, 3) in the laser frame; n (N, 3),
    d (N,) the plane n·p = d in the camera frame. p_c = Rᵀ (p_l − t).
    """
    R = rpy_to_matrix(*x[3:])
    pc = (pts - x[:3]) @ R  # rows: Rᵀ (p − t)
    return np.einsum("ij,ij->i", pc, n) - d


def plane_residuals_jacobian(x: np.ndarray, pts: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Analytic ∂e/∂x (N, 6) of :func:`plane_residuals`."""
    R = rpy_to_matrix(*x[3:])
    dR = rpy_to_matrix_jacobian(*x[3:])  # (3, 3, 3)
    J = np.empty((pts.shape[0], 6))
    J[:, :3] = -(n @ R.T)  # e = nᵀRᵀ(p − t) → ∂e/∂t = −(R n)ᵀ
    q = pts - x[:3]
    for k in range(3):
        J[:, 3 + k] = np.einsum("ij,ij->i", q @ dR[:, :, k], n)
    return J


def plane_of(rvec: np.ndarray, tvec: np.ndarray) -> tuple[np.ndarray, float]:
    R = cv2.Rodrigues(np.asarray(rvec, dtype=float))[0]
    nrm = R[:, 2]
    return nrm, float(nrm @ np.asarray(tvec, dtype=float).ravel())


def linear_init(pts: np.ndarray, n: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Zhang–Pless linear step: nᵀ H [x, y, 1]ᵀ = d with H = [r1 r2 t] of camera_T_laser,
    then the nearest rotation to [r1 r2 r1×r2]. Returns laser_T_camera xyzrpy."""
    q = np.stack([pts[:, 0], pts[:, 1], np.ones(len(pts))], axis=1)
    A = np.einsum("ij,ik->ijk", q, n).reshape(len(pts), 9)  # row · vec(Hᵀ) with H columns
    h, *_ = np.linalg.lstsq(A, d, rcond=None)
    H = h.reshape(3, 3).T  # columns r1, r2, t
    r1, r2, t = H[:, 0], H[:, 1], H[:, 2]
    M = np.stack([r1, r2, np.cross(r1, r2)], axis=1)
    U, _, Vt = np.linalg.svd(M)
    Rcl = U @ np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    scale = 0.5 * (np.linalg.norm(r1) + np.linalg.norm(r2))
    tcl = t / max(scale, 1e-9)
    Rlc = Rcl.T
    return np.concatenate([-Rlc @ tcl, matrix_to_rpy(Rlc)])


# --------------------------------------------------------------------------- front-ends


def board_pose(
    corners: np.ndarray, board: BoardSpec, intr: CameraIntrinsics
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    obj = board.object_points()
    ok, rvec, tvec = cv2.solvePnP(obj, corners, intr.K, _dist9(intr), flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise InputError("solvePnP failed")
    rvec, tvec = cv2.solvePnPRefineLM(obj, corners, intr.K, _dist9(intr), rvec, tvec)
    proj, jac = cv2.projectPoints(obj, rvec, tvec, intr.K, _dist5(intr))
    res = (proj.reshape(-1, 2) - corners).ravel()
    # jac columns: rvec(3) tvec(3) f(2) c(2) dist(5)
    return rvec.ravel(), tvec.ravel(), jac[:, :6], jac[:, 6:15], res


def _dist5(intr: CameraIntrinsics) -> np.ndarray:
    D = np.zeros(5)
    D[: min(5, intr.D.size)] = intr.D[:5]
    return D


_dist9 = _dist5


def predicted_board_segment(
    x_guess: np.ndarray, rvec: np.ndarray, tvec: np.ndarray, board: BoardSpec
) -> tuple[np.ndarray, np.ndarray] | None:
    """Where the board outline cuts the scan plane, in the laser frame, for a guessed extrinsic."""
    lTc = Pose3.from_xyzrpy(x_guess)
    cTb = Pose3(cv2.Rodrigues(rvec)[0], tvec)
    lTb = lTc.compose(cTb)
    x0, y0, x1, y1 = board.extent
    corners = lTb.transform_points(np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]]))
    pts = []
    for a, b in zip(corners, np.roll(corners, -1, axis=0), strict=True):
        if (a[2] > 0) != (b[2] > 0):
            s = a[2] / (a[2] - b[2])
            pts.append((a + s * (b - a))[:2])
    if len(pts) != 2:
        return None
    return np.array(pts[0]), np.array(pts[1])


def auto_board_beams(
    scan: LaserScan,
    segment: tuple[np.ndarray, np.ndarray] | None,
    board_width: float,
    gate: float = 0.15,
    trim: int = 2,
) -> np.ndarray:
    """Beams on the board: near the predicted segment when a guess exists, otherwise the
    nearest straight run whose length matches the board. Edge beams (mixed pixels) trimmed."""
    ok = scan.valid
    ang = scan.angles
    r = np.where(ok, scan.ranges, np.nan)
    pts = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)
    if segment is not None:
        a, b = segment
        ab = b - a
        s = np.clip(((pts - a) @ ab) / (ab @ ab), 0.0, 1.0)
        dist = np.linalg.norm(pts - (a + s[:, None] * ab), axis=1)
        cand = ok & (dist < gate)
    else:
        cand = ok & (np.abs(ang) < np.deg2rad(70))
    # contiguous runs without range jumps
    idx = np.flatnonzero(cand)
    if idx.size == 0:
        return idx
    jump = np.abs(np.diff(r[idx])) > 0.05
    gaps = np.diff(idx) > 2
    breaks = np.flatnonzero(jump | gaps) + 1
    runs = np.split(idx, breaks)
    best, best_score = None, np.inf
    for run in runs:
        if run.size < 8:
            continue
        p = pts[run]
        length = float(np.linalg.norm(p[-1] - p[0]))
        c = p.mean(axis=0)
        _, sv, _ = np.linalg.svd(p - c, full_matrices=False)
        straight = sv[1] / np.sqrt(run.size) < 0.02
        if segment is None and not (0.4 * board_width < length < 1.6 * board_width and straight):
            continue
        score = -run.size if segment is not None else float(np.linalg.norm(c))
        if score < best_score:
            best, best_score = run, score
    if best is None or best.size <= 2 * trim + 4:
        return np.array([], dtype=int)
    return best[trim:-trim]


def extract_views(
    ds: LaserCameraDataset, intr: CameraIntrinsics
) -> tuple[list[BoardView], dict[str, str]]:
    views, rejected = [], {}
    x0, _, x1, _ = ds.board.extent
    for img, scan, name, manual in zip(ds.images, ds.scans, ds.names, ds.beams, strict=True):
        c = find_corners(img, ds.board)
        if c is None:
            rejected[name] = "board not found in image"
            continue
        rvec, tvec, jp, ji, res = board_pose(c, ds.board, intr)
        if manual is not None:
            beams = np.concatenate([np.arange(a, b + 1) for a, b in manual])
            beams = beams[scan.valid[beams]]
        else:
            seg = None
            if ds.initial_guess is not None:
                seg = predicted_board_segment(ds.initial_guess, rvec, tvec, ds.board)
            beams = auto_board_beams(scan, seg, x1 - x0)
        if beams.size < 8:
            rejected[name] = "too few laser points on the board"
            continue
        views.append(
            BoardView(name, rvec, tvec, jp, ji, res, beams, scan.ranges[beams], scan.angles[beams])
        )
    return views, rejected


# --------------------------------------------------------------------------- estimation


def _stack(views: list[BoardView]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    pts, n, d, owner = [], [], [], []
    for k, v in enumerate(views):
        nrm, dd = plane_of(v.rvec, v.tvec)
        pts.append(v.points)
        n.append(np.repeat(nrm[None], len(v.rho), axis=0))
        d.append(np.full(len(v.rho), dd))
        owner.append(np.full(len(v.rho), k))
    return np.concatenate(pts), np.concatenate(n), np.concatenate(d), np.concatenate(owner)


def _residual_cov(
    x: np.ndarray,
    views: list[BoardView],
    pts: np.ndarray,
    owner: np.ndarray,
    range_sigma: float,
    bearing_sigma: float,
    pixel_sigma: float,
    intr_cov: np.ndarray,
) -> np.ndarray:
    """Covariance of the stacked plane residuals: laser noise (diagonal, eq. 3.4–3.8) +
    board-pose noise (block per image from PnP) + intrinsics noise (shared by all images)."""
    R = rpy_to_matrix(*x[3:])
    rho = np.hypot(pts[:, 0], pts[:, 1])
    phi = np.arctan2(pts[:, 1], pts[:, 0])
    C2 = polar_to_cartesian_cov(rho, phi, range_sigma, bearing_sigma)
    N = len(pts)
    # laser part: e = nᵀ Rᵀ p + …, ∂e/∂p_xy = (R n)ᵀ[:2]
    n_all = np.concatenate(
        [np.repeat(plane_of(v.rvec, v.tvec)[0][None], len(v.rho), 0) for v in views]
    )
    g = (n_all @ R.T)[:, :2]
    S = np.diag(np.einsum("ni,nij,nj->n", g, C2, g))
    # board-pose part: e depends on (rvec, tvec) through n and d; numerical ∂e/∂pose per view
    Jpose = np.zeros((N, 6 * len(views)))
    Jintr_pose = []  # d(pose_k)/d(intrinsics)
    for k, v in enumerate(views):
        sel = owner == k
        base = np.concatenate([v.rvec, v.tvec])
        for j in range(6):
            h = 1e-6
            dp = base.copy()
            dp[j] += h
            dm = base.copy()
            dm[j] -= h
            ep = plane_residuals(x, pts[sel], *_nd(dp, sel.sum()))
            em = plane_residuals(x, pts[sel], *_nd(dm, sel.sum()))
            Jpose[sel, 6 * k + j] = (ep - em) / (2 * h)
        A = np.linalg.pinv(v.J_pose)  # pose = argmin ‖proj − corners‖ → dpose = −A (J_i dθ + noise)
        Jintr_pose.append(-A @ v.J_intr)
    npose = 6 * len(views)
    Cpose = np.zeros((npose, npose))
    for k, v in enumerate(views):
        Cpose[6 * k : 6 * k + 6, 6 * k : 6 * k + 6] = pixel_sigma**2 * np.linalg.inv(
            v.J_pose.T @ v.J_pose
        )
    B = np.concatenate(Jintr_pose, axis=0)  # (6m, 9)
    Cpose = Cpose + B @ intr_cov @ B.T
    return S + Jpose @ Cpose @ Jpose.T


def _nd(pose6: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    nrm, d = plane_of(pose6[:3], pose6[3:])
    return np.repeat(nrm[None], m, axis=0), np.full(m, d)


def intrinsics_covariance(intr: CameraIntrinsics) -> np.ndarray:
    """Diagonal 9×9 covariance from the σ stored with the intrinsics (zero when unknown)."""
    s = np.zeros(N_INTR)
    if intr.K_std is not None:
        s[:4] = [intr.K_std[0, 0], intr.K_std[1, 1], intr.K_std[0, 2], intr.K_std[1, 2]]
    if intr.D_std is not None:
        s[4 : 4 + min(5, intr.D_std.size)] = intr.D_std[:5]
    return np.diag(s**2)


@single_blas_thread
def calibrate_laser_camera(
    ds: LaserCameraDataset,
    intrinsics: CameraIntrinsics | None = None,
    intrinsics_cov: np.ndarray | None = None,
) -> LaserCameraCalibration:
    intr = intrinsics or ds.intrinsics
    icov = intrinsics_covariance(intr) if intrinsics_cov is None else intrinsics_cov
    views, rejected = extract_views(ds, intr)
    if len(views) < 3:
        raise InputError(
            f"laser-camera dataset: only {len(views)} usable pairs (need ≥ 3): {rejected}"
        )
    allres = np.concatenate([v.residual for v in views])
    dof = allres.size - 6 * len(views)
    pixel_sigma = float(np.sqrt(allres @ allres / max(dof, 1)))
    sr = ds.laser.range_sigma
    sb = np.deg2rad(ds.laser.bearing_sigma_deg)
    keep = [np.ones(len(v.rho), dtype=bool) for v in views]
    x0 = None
    x = None
    for _ in range(3):  # GLS, then reject 4σ outliers (mixed pixels) and redo
        vs = [_subset(v, m) for v, m in zip(views, keep, strict=True)]
        pts, n, d, owner = _stack(vs)
        if x0 is None:
            x0 = linear_init(pts, n, d)
            x = x0.copy()
        C = _residual_cov(x, vs, pts, owner, sr, sb, pixel_sigma, icov)
        L = np.linalg.cholesky(C)

        def fun(p, pts=pts, n=n, d=d, L=L):
            return solve_triangular(L, plane_residuals(p, pts, n, d), lower=True)

        def jac(p, pts=pts, n=n, L=L):
            return solve_triangular(L, plane_residuals_jacobian(p, pts, n), lower=True)

        sol = least_squares(fun, x, jac=jac, method="lm", xtol=1e-12, ftol=1e-12)
        x = sol.x
        e = plane_residuals(x, pts, n, d)
        z = e / np.sqrt(np.diag(C))
        new_keep, off = [], 0
        changed = False
        for m in keep:
            idx = np.flatnonzero(m)
            zz = z[off : off + idx.size]
            off += idx.size
            m2 = m.copy()
            m2[idx[np.abs(zz) > 4.0]] = False
            changed |= bool((m2 != m).any())
            new_keep.append(m2)
        keep = new_keep
        if not changed:
            break
    vs = [_subset(v, m) for v, m in zip(views, keep, strict=True)]
    pts, n, d, owner = _stack(vs)
    C = _residual_cov(x, vs, pts, owner, sr, sb, pixel_sigma, icov)
    L = np.linalg.cholesky(C)
    Jw = solve_triangular(L, plane_residuals_jacobian(x, pts, n), lower=True)
    rw = solve_triangular(L, plane_residuals(x, pts, n, d), lower=True)
    chi2_dof = float(rw @ rw / max(len(rw) - 6, 1))
    cov = np.linalg.inv(Jw.T @ Jw) * max(1.0, chi2_dof)  # inflate only if the model is optimistic
    e = plane_residuals(x, pts, n, d)
    rms = {v.name: float(np.sqrt(np.mean(e[owner == k] ** 2)) * 1000) for k, v in enumerate(vs)}
    return LaserCameraCalibration(x, 0.5 * (cov + cov.T), x0, chi2_dof, len(pts), vs, rms, rejected)


def _subset(v: BoardView, m: np.ndarray) -> BoardView:
    return BoardView(
        v.name, v.rvec, v.tvec, v.J_pose, v.J_intr, v.residual, v.beams[m], v.rho[m], v.phi[m]
    )


def project_laser_points(
    x: np.ndarray, cov_x: np.ndarray, pts: np.ndarray, C_pts: np.ndarray, intr: CameraIntrinsics
) -> tuple[np.ndarray, np.ndarray]:
    """Pixels of laser points and their 2×2 covariance from the point noise and the extrinsic
    covariance (first order, numerical Jacobians — thesis Fig. 4.5(d), 4.7)."""

    def proj(xx: np.ndarray, pp: np.ndarray) -> np.ndarray:
        lTc = Pose3.from_xyzrpy(xx)
        pc = lTc.inverse().transform_points(pp)
        uv = cv2.projectPoints(pc, np.zeros(3), np.zeros(3), intr.K, _dist5(intr))[0]
        return uv.reshape(-1, 2)

    uv = proj(x, pts)
    N = len(pts)
    Jx = np.zeros((N, 2, 6))
    for j in range(6):
        h = 1e-6
        dx = np.zeros(6)
        dx[j] = h
        Jx[:, :, j] = (proj(x + dx, pts) - proj(x - dx, pts)) / (2 * h)
    Jp = np.zeros((N, 2, 2))
    for j in range(2):
        h = 1e-6
        dp = np.zeros(3)
        dp[j] = h
        Jp[:, :, j] = (proj(x, pts + dp) - proj(x, pts - dp)) / (2 * h)
    C = np.einsum("nij,jk,nlk->nil", Jx, cov_x, Jx) + np.einsum("nij,njk,nlk->nil", Jp, C_pts, Jp)
    return uv, C


def intrinsics_vec(intr: CameraIntrinsics) -> np.ndarray:
    return intrinsics_vector(intr)
