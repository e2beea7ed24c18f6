"""Laser identification → image pixel, with its 2×2 covariance (thesis §5.3, eq. 5.1–5.8).

The laser gives the pallet face centre at the scan plane (z = 0 in the laser frame). It is
moved into the camera optical frame with the calibrated laser_T_camera (eq. 5.1), projected
with the pinhole + plumb-bob distortion model (eq. 5.2–5.5, identical to cv2.projectPoints
when the skew α is zero) and its uncertainty is propagated with the 2×19 Jacobian J₂ over

    [x_LC, y_LC, z_LC, roll_LC, pitch_LC, yaw_LC,          (extrinsics, laser_T_camera)
     fx, fy, cx, cy, k1, k2, k3, k4, k5, α,               (intrinsics, thesis naming)
     x_plt, y_plt, z_plt]                                  (laser identification)

in the thesis's order (eq. 5.6). Thesis k3, k4 are the tangential terms (OpenCV p1, p2) and
k5 the r⁶ term (OpenCV k3), so the OpenCV vector D = [k1, k2, p1, p2, k3] maps 1:1 onto
thesis [k1, k2, k3, k4, k5]. z_plt has σ = error_z = d·tan(δ/2), the beam-cone height
uncertainty (eq. 5.8). Everything is vectorised over N points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from forksight.formats import CameraIntrinsics
from forksight.geometry import rpy_to_matrix, rpy_to_matrix_jacobian

Array = NDArray[np.float64]

PARAM_NAMES: tuple[str, ...] = (
    "x_LC", "y_LC", "z_LC", "roll_LC", "pitch_LC", "yaw_LC",
    "fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4", "k5", "alpha",
    "x_plt", "y_plt", "z_plt",
)
N_PARAMS = 19
EXT = slice(0, 6)
INT = slice(6, 16)
PLT = slice(16, 19)


def intrinsic_vector(intr: CameraIntrinsics) -> Array:
    """[fx, fy, cx, cy, k1, k2, k3(=p1), k4(=p2), k5(=k3), α] from an OpenCV K, D."""
    K = np.asarray(intr.K, dtype=float)
    D = np.zeros(5)
    d = np.asarray(intr.D, dtype=float).ravel()
    D[: min(5, d.size)] = d[:5]
    alpha = K[0, 1] / K[0, 0]  # eq. 5.5: K[0,1] = fx·α
    return np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], *D, alpha])


def intrinsic_cov(intr: CameraIntrinsics) -> Array:
    """Diagonal 10×10 covariance of the intrinsics (thesis: uncorrelated, §5.3)."""
    sig = np.zeros(10)
    if intr.K_std is not None:
        Ks = np.asarray(intr.K_std, dtype=float)
        sig[:4] = [Ks[0, 0], Ks[1, 1], Ks[0, 2], Ks[1, 2]]
        sig[9] = Ks[0, 1] / float(intr.K[0, 0])  # σ of fx·α → σ of α
    if intr.D_std is not None:
        ds = np.asarray(intr.D_std, dtype=float).ravel()
        sig[4 : 4 + min(5, ds.size)] = ds[:5]
    return np.diag(sig**2)


def beam_height_sigma(distance: ArrayLike, divergence_deg: float) -> Array:
    """error_z = d·tan(δ/2): where inside the beam cone the face was hit (thesis §5.3)."""
    return np.asarray(distance, dtype=float) * np.tan(np.deg2rad(divergence_deg) / 2.0)


def laser_to_camera(xyzrpy: ArrayLike, pts: ArrayLike) -> Array:
    """Eq. 5.1: P_camera = H_extrinsic · P_laser with H = (laser_T_camera)⁻¹."""
    e = np.asarray(xyzrpy, dtype=float).ravel()
    R = rpy_to_matrix(*e[3:6])
    return (np.asarray(pts, dtype=float).reshape(-1, 3) - e[:3]) @ R  # Rᵀ(p − t), row form


def _distort(a: Array, b: Array, k: Array) -> tuple[Array, Array]:
    k1, k2, k3, k4, k5 = k
    r2 = a * a + b * b  # eq. 5.3 (r²)
    radial = 1.0 + k1 * r2 + k2 * r2**2 + k5 * r2**3
    ad = a * radial + 2.0 * k3 * a * b + k4 * (r2 + 2.0 * a * a)  # eq. 5.4
    bd = b * radial + k3 * (r2 + 2.0 * b * b) + 2.0 * k4 * a * b
    return ad, bd


def project_camera_points(intr_vec: ArrayLike, pc: ArrayLike) -> Array:
    """Eq. 5.2–5.5 for (N, 3) points in the optical frame → (N, 2) pixels."""
    q = np.asarray(intr_vec, dtype=float).ravel()
    fx, fy, cx, cy = q[:4]
    alpha = q[9]
    pc = np.asarray(pc, dtype=float).reshape(-1, 3)
    a = pc[:, 0] / pc[:, 2]  # eq. 5.2
    b = pc[:, 1] / pc[:, 2]
    ad, bd = _distort(a, b, q[4:9])
    return np.stack([fx * (ad + alpha * bd) + cx, fy * bd + cy], axis=1)  # eq. 5.5


def project_params(theta: ArrayLike) -> Array:
    """The full 19-parameter measurement function for ONE point → (2,) pixel."""
    th = np.asarray(theta, dtype=float).ravel()
    pc = laser_to_camera(th[EXT], th[PLT][None, :])
    return project_camera_points(th[INT], pc)[0]


def projection_jacobian(xyzrpy: ArrayLike, intr_vec: ArrayLike, pts: ArrayLike
                        ) -> tuple[Array, Array, Array]:
    """Pixels (N, 2), depths z_cam (N,) and J₂ (N, 2, 19) of eq. 5.6, analytically."""
    e = np.asarray(xyzrpy, dtype=float).ravel()
    q = np.asarray(intr_vec, dtype=float).ravel()
    P = np.asarray(pts, dtype=float).reshape(-1, 3)
    n = P.shape[0]
    R = rpy_to_matrix(*e[3:6])
    dR = rpy_to_matrix_jacobian(*e[3:6])  # (3, 3, 3), last axis = roll/pitch/yaw
    d = P - e[:3]
    pc = d @ R  # (N, 3) = Rᵀ d
    # dpc/d[t, rpy, p]  (N, 3, 9)
    dpc = np.zeros((n, 3, 9))
    dpc[:, :, 0:3] = -R.T
    dpc[:, :, 3:6] = np.einsum("jik,nj->nik", dR, d)  # (dR/dk)ᵀ d
    dpc[:, :, 6:9] = R.T
    x, y, z = pc[:, 0], pc[:, 1], pc[:, 2]
    a, b = x / z, y / z
    dab = np.zeros((n, 2, 3))  # eq. 5.2 derivative
    dab[:, 0, 0] = 1.0 / z
    dab[:, 0, 2] = -x / z**2
    dab[:, 1, 1] = 1.0 / z
    dab[:, 1, 2] = -y / z**2

    fx, fy, cx, cy = q[:4]
    k1, k2, k3, k4, k5 = q[4:9]
    alpha = q[9]
    r2 = a * a + b * b
    radial = 1.0 + k1 * r2 + k2 * r2**2 + k5 * r2**3
    drad = k1 + 2.0 * k2 * r2 + 3.0 * k5 * r2**2  # d radial / d r²
    ad, bd = _distort(a, b, q[4:9])
    ddist = np.zeros((n, 2, 2))  # d[ad, bd]/d[a, b]
    ddist[:, 0, 0] = radial + 2.0 * a * a * drad + 2.0 * k3 * b + 6.0 * k4 * a
    ddist[:, 0, 1] = 2.0 * a * b * drad + 2.0 * k3 * a + 2.0 * k4 * b
    ddist[:, 1, 0] = 2.0 * a * b * drad + 2.0 * k3 * a + 2.0 * k4 * b
    ddist[:, 1, 1] = radial + 2.0 * b * b * drad + 6.0 * k3 * b + 2.0 * k4 * a
    dk = np.zeros((n, 2, 5))  # d[ad, bd]/d[k1..k5]
    dk[:, 0] = np.stack([a * r2, a * r2**2, 2 * a * b, r2 + 2 * a * a, a * r2**3], axis=1)
    dk[:, 1] = np.stack([b * r2, b * r2**2, r2 + 2 * b * b, 2 * a * b, b * r2**3], axis=1)
    dpix = np.array([[fx, fx * alpha], [0.0, fy]])  # d[u, v]/d[ad, bd], eq. 5.5

    J = np.zeros((n, 2, N_PARAMS))
    chain = dpix @ ddist @ dab  # (N, 2, 3): pixel w.r.t. camera-frame point
    geo = chain @ dpc  # (N, 2, 9)
    J[:, :, EXT] = geo[:, :, 0:6]
    J[:, :, PLT] = geo[:, :, 6:9]
    J[:, 0, 6] = ad + alpha * bd  # fx
    J[:, 1, 7] = bd  # fy
    J[:, 0, 8] = 1.0  # cx
    J[:, 1, 9] = 1.0  # cy
    J[:, :, 10:15] = dpix @ dk
    J[:, 0, 15] = fx * bd  # α
    uv = np.stack([fx * (ad + alpha * bd) + cx, fy * bd + cy], axis=1)
    return uv, z, J


@dataclass
class Projection:
    """Projected laser identifications: pixel, covariance C* (eq. 5.6), depth, Jacobian."""

    uv: Array  # (N, 2)
    cov: Array  # (N, 2, 2)
    depth: Array  # (N,) z in the optical frame (≤ 0: behind the camera)
    jacobian: Array  # (N, 2, 19)
    input_cov: Array  # (N, 19, 19) C_LI of eq. 5.7


def input_covariance(ext_cov: ArrayLike, intr_cov: ArrayLike, xy_cov: ArrayLike,
                     sigma_z: ArrayLike) -> Array:
    """Eq. 5.7–5.8: C_LI = diag(C_extrinsic, C_intrinsic, C_xy, error_z²), (N, 19, 19).

    The thesis takes C diagonal; a full 6×6 extrinsic covariance (as our calibration
    provides) is used as is — it reduces to the thesis when the off-diagonals are zero.
    """
    xy = np.asarray(xy_cov, dtype=float).reshape(-1, 2, 2)
    sz = np.broadcast_to(np.asarray(sigma_z, dtype=float), (xy.shape[0],))
    C = np.zeros((xy.shape[0], N_PARAMS, N_PARAMS))
    C[:, EXT, EXT] = np.asarray(ext_cov, dtype=float)
    C[:, INT, INT] = np.asarray(intr_cov, dtype=float)
    C[:, 16:18, 16:18] = xy
    C[:, 18, 18] = sz**2
    return C


def project_identifications(xy: ArrayLike, xy_cov: ArrayLike, xyzrpy: ArrayLike,
                            ext_cov: ArrayLike, intr: CameraIntrinsics,
                            divergence_deg: float, z: float = 0.0) -> Projection:
    """Project (N, 2) pallet positions (laser frame) with their (N, 2, 2) cov.

    ``z`` = 0 is the thesis's scan-plane point (§5.3); a camera whose corrected peak denotes
    another point of the face (e.g. its centre) is compared at that height instead.
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    pts = np.column_stack([xy, np.full(len(xy), float(z))])  # eq. 5.1 input point
    q = intrinsic_vector(intr)
    uv, depth, J = projection_jacobian(xyzrpy, q, pts)
    sz = beam_height_sigma(np.hypot(xy[:, 0], xy[:, 1]), divergence_deg)
    C_li = input_covariance(ext_cov, intrinsic_cov(intr), xy_cov, sz)
    cov = J @ C_li @ np.transpose(J, (0, 2, 1))  # eq. 5.6: C* = J₂ C_LI J₂ᵀ
    cov = 0.5 * (cov + np.transpose(cov, (0, 2, 1)))
    return Projection(uv=uv, cov=cov, depth=depth, jacobian=J, input_cov=C_li)
