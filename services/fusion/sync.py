"""Laser–camera time synchronisation through odometry (thesis §5.4).

The safety laser cannot be triggered, so its scan and the camera frame are taken at different
instants. While the AGV moves, that shifts the true laser→camera geometry by roughly
e = v·δt (§5.4, Fig. 5.15). Instead of stopping the vehicle (the thesis's choice) we express
the laser identification at the camera instant with a constant-twist motion model from the
odometry and inflate its covariance by the motion uncertainty; when that residual is too
large the pair is refused rather than fused.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from forksight.geometry import Pose2, compose2_jacobians, inverse2_jacobian
from forksight.messages import Odometry

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Motion:
    """Body twist between the two acquisitions and its uncertainty.

    ``cov`` is the 3×3 covariance of [v, ω, δt]: velocity noise of the odometry and the
    timestamp jitter of the two sensors.
    """

    v: float
    omega: float
    cov: Array

    @staticmethod
    def from_odometry(odom: Odometry, sigma_v: tuple[float, float] = (0.01, 0.03),
                      sigma_omega: tuple[float, float] = (0.005, 0.03),
                      sigma_dt: float = 0.002) -> Motion:
        """σ = absolute + relative·|value| for v and ω (wheel odometry grows with speed)."""
        sv = sigma_v[0] + sigma_v[1] * abs(odom.v)
        sw = sigma_omega[0] + sigma_omega[1] * abs(odom.omega)
        return Motion(float(odom.v), float(odom.omega), np.diag([sv**2, sw**2, sigma_dt**2]))


def _sinc(x: Array | float) -> tuple[float, float]:
    """sin(x)/x and its derivative, with series near 0."""
    x = float(x)
    if abs(x) < 1e-4:
        return 1.0 - x * x / 6.0, -x / 3.0 + x**3 / 30.0
    return np.sin(x) / x, (x * np.cos(x) - np.sin(x)) / (x * x)


def arc_motion(v: float, omega: float, dt: float) -> tuple[Pose2, Array]:
    """vehicle(t)_T_vehicle(t+dt) under constant (v, ω) and d/d[v, ω, dt] (3×3).

    Exact for a constant twist: the chord of length s·sinc(φ/2) at heading φ/2, s = v·dt,
    φ = ω·dt. With ω = 0 this is the thesis's e = v·δt.
    """
    s, phi = v * dt, omega * dt
    h = 0.5 * phi
    sc, dsc = _sinc(h)
    ch, sh = np.cos(h), np.sin(h)
    pose = Pose2(s * sc * ch, s * sc * sh, phi)
    d_sphi = np.array([  # d[x, y, θ]/d[s, φ]
        [sc * ch, s * (0.5 * dsc * ch - 0.5 * sc * sh)],
        [sc * sh, s * (0.5 * dsc * sh + 0.5 * sc * ch)],
        [0.0, 1.0],
    ])
    d_in = np.array([[dt, 0.0, v], [0.0, dt, omega]])  # d[s, φ]/d[v, ω, dt]
    return pose, d_sphi @ d_in


def laser_motion(vehicle_T_laser: Pose2, v: float, omega: float, dt: float
                 ) -> tuple[Pose2, Array]:
    """laser(t+dt)_T_laser(t) = VL⁻¹ ∘ M⁻¹ ∘ VL and its Jacobian w.r.t. [v, ω, dt]."""
    M, J_m = arc_motion(v, omega, dt)
    Minv = M.inverse()
    A = vehicle_T_laser.inverse()
    B = Minv.compose(vehicle_T_laser)
    L = A.compose(B)
    _, jb_ab = compose2_jacobians(A, B)
    ja_mv, _ = compose2_jacobians(Minv, vehicle_T_laser)
    J = jb_ab @ ja_mv @ inverse2_jacobian(M) @ J_m
    return L, J


@dataclass
class Compensated:
    """A laser pose moved to the camera instant, with the motion share of its covariance."""

    pose: Array  # (3,) [x, y, θ] in laser(t_camera)
    cov: Array  # (3, 3) total
    motion_cov: Array  # (3, 3) share caused by the motion uncertainty
    dt: float


def compensate(pose: ArrayLike, cov: ArrayLike, vehicle_T_laser: Pose2, motion: Motion,
               dt: float) -> Compensated:
    """Express a laser identification taken dt seconds before the image at the image instant.

    Covariance: J_p C Jᵀ_p + J_m C_m Jᵀ_m (first order, independent inputs).
    """
    P = Pose2.from_array(pose)
    L, J_l = laser_motion(vehicle_T_laser, motion.v, motion.omega, dt)
    ja, jb = compose2_jacobians(L, P)
    out = L.compose(P)
    C_p = jb @ np.asarray(cov, dtype=float) @ jb.T
    Jm = ja @ J_l
    C_m = Jm @ np.asarray(motion.cov, dtype=float) @ Jm.T
    C = C_p + C_m
    return Compensated(out.as_array(), 0.5 * (C + C.T), 0.5 * (C_m + C_m.T), float(dt))


def match_by_time(laser_ns: ArrayLike, camera_ns: ArrayLike, max_dt_ns: int
                  ) -> list[tuple[int, int, int]]:
    """Pair each laser timestamp with the nearest camera timestamp within max_dt_ns.

    Returns (laser index, camera index, camera − laser in ns). Vectorised via searchsorted.
    """
    lt = np.asarray(laser_ns, dtype=np.int64).ravel()
    ct = np.asarray(camera_ns, dtype=np.int64).ravel()
    if lt.size == 0 or ct.size == 0:
        return []
    order = np.argsort(ct, kind="stable")
    cs = ct[order]
    k = np.searchsorted(cs, lt)
    lo = np.clip(k - 1, 0, cs.size - 1)
    hi = np.clip(k, 0, cs.size - 1)
    pick = np.where(np.abs(cs[hi] - lt) < np.abs(cs[lo] - lt), hi, lo)
    dts = cs[pick] - lt
    ok = np.abs(dts) <= max_dt_ns
    return [(int(i), int(order[pick[i]]), int(dts[i])) for i in np.flatnonzero(ok)]


def beam_time_offset(xy: ArrayLike, start_angle: float, period_s: float) -> Array:
    """Seconds from the scan stamp to the instant the pallet was measured (§5.4).

    A scan's stamp is the time of its first beam (ROS/Foxglove convention, and the
    simulator's); the mirror turns 2π per period, so the beam at bearing β fires
    (β − start_angle)/2π · period later — at 1 m/s that is ~3 cm for a pallet straight
    ahead of an S3000 (120 ms period). Identifications averaged over several scans are
    only meaningful while stopped (thesis §3.3), where the offset does not matter.
    """
    p = np.asarray(xy, dtype=float).reshape(-1, 2)
    return (np.arctan2(p[:, 1], p[:, 0]) - start_angle) / (2.0 * np.pi) * period_s
