"""Measurement chain of the pick (thesis §6.3, Fig. 6.12): vehicle → laser → pallet → approach.

The reference pose the AGV drives to before its straight fork entry is a *derived*
measurement: vehicle–laser calibration ∘ laser identification ∘ a fixed back-off along the
fork-entry axis. Its covariance, from the 6×6 input covariance and analytic Jacobians, is what
the safety check compares with the admissible error region.

Frame note: our pallet frame has +x pointing into the pallet (fork-entry axis), so the back-off
is ``[-standoff, 0, 0]``; the thesis's pallet frame points out of the face and writes
``[L_forks, 0, π]`` (eq. 6.9). Both give the same reference pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from forksight.geometry import Pose2, wrap_angle
from forksight.uncertainty import block_diag, propagate

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ChainResult:
    """Every pose of the chain in the vehicle frame, with its covariance (for Fig. 6.13)."""

    vehicle_T_laser: Pose2
    cov_laser: Array  # C_V2L
    laser_T_pallet: Pose2
    cov_identification: Array  # C_L2P, laser frame
    vehicle_T_pallet: Pose2
    cov_pallet: Array  # C_V2P = J68 C J68ᵀ
    reference: Pose2  # P_FP, vehicle frame
    cov_reference: Array  # 3×3, vehicle frame
    jacobian: Array  # 3×6 d reference / d [x,y,θ]_V2L, [x,y,θ]_L2P
    input_cov: Array  # 6×6 (eq. 6.3)
    standoff: float

    @property
    def cov_reference_local(self) -> Array:
        """Reference covariance in the reference pose's own axes [longitudinal, lateral, θ]:
        the frame of the admissible error region (errors measured from the target pose)."""
        return to_local(self.cov_reference, self.reference.theta)


def to_local(cov: ArrayLike, theta: float) -> Array:
    """Rotate a vehicle-frame [x, y, θ] covariance into axes aligned with heading θ."""
    c, s = np.cos(theta), np.sin(theta)
    R = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # Rᵀ of the heading
    return propagate(R, cov)


def input_covariance(cov_v2l: ArrayLike, cov_l2p: ArrayLike) -> Array:
    """Eq. 6.3: calibration and identification are independent → block diagonal 6×6."""
    return block_diag(cov_v2l, cov_l2p)


def chain_pose(params: ArrayLike, standoff: float) -> Array:
    """Nonlinear chain: reference pose [x, y, θ] (vehicle frame) from the 6 inputs."""
    xv, yv, tv, xp, yp, tp = np.asarray(params, dtype=float).reshape(6)
    # eq. 6.4–6.7: H_V2P = H_V2L H_L2P
    cv, sv = np.cos(tv), np.sin(tv)
    x = xv + cv * xp - sv * yp
    y = yv + sv * xp + cv * yp
    a = tv + tp
    # eq. 6.9: P_FP = H_V2P H_P2FP with P2FP = [-standoff, 0, 0] (module docstring)
    ca, sa = np.cos(a), np.sin(a)
    return np.array([x - ca * standoff, y - sa * standoff, float(wrap_angle(a))])


def chain_jacobian(params: ArrayLike, standoff: float) -> Array:
    """Analytic 3×6 Jacobian: J(6.10) · J(6.8)."""
    xv, yv, tv, xp, yp, tp = np.asarray(params, dtype=float).reshape(6)
    cv, sv = np.cos(tv), np.sin(tv)
    # eq. 6.8
    j68 = np.array(
        [
            [1.0, 0.0, -yp * cv - xp * sv, cv, -sv, 0.0],
            [0.0, 1.0, xp * cv - yp * sv, sv, cv, 0.0],
            [0.0, 0.0, 1.0, 0.0, 0.0, 1.0],
        ]
    )
    # eq. 6.10 with α = θ_V2P, β = θ_P2FP = 0, x_P2FP = -standoff, y_P2FP = 0
    alpha, beta = tv + tp, 0.0
    xf, yf = -standoff, 0.0
    sa, ca, sb, cb = np.sin(alpha), np.cos(alpha), np.sin(beta), np.cos(beta)
    j610 = np.array(
        [
            [1.0, 0.0, yf * (sa * sb - ca * cb) - xf * (ca * sb + cb * sa)],
            [0.0, 1.0, -xf * (sa * sb - ca * cb) - yf * (ca * sb + cb * sa)],
            [0.0, 0.0, 1.0],
        ]
    )
    return j610 @ j68


def pallet_jacobian(params: ArrayLike) -> Array:
    """Eq. 6.8 alone: d vehicle_T_pallet / d inputs (3×6)."""
    return chain_jacobian(params, 0.0)


def measurement_chain(
    vehicle_T_laser: Pose2 | ArrayLike,
    cov_v2l: ArrayLike,
    laser_T_pallet: Pose2 | ArrayLike,
    cov_l2p: ArrayLike,
    standoff: float,
) -> ChainResult:
    """Reference pose at ``standoff`` in front of the pallet face, and its covariance."""
    v2l = (
        vehicle_T_laser if isinstance(vehicle_T_laser, Pose2) else Pose2.from_array(vehicle_T_laser)
    )
    l2p = laser_T_pallet if isinstance(laser_T_pallet, Pose2) else Pose2.from_array(laser_T_pallet)
    params = np.concatenate([v2l.as_array(), l2p.as_array()])
    C = input_covariance(cov_v2l, cov_l2p)
    jp = pallet_jacobian(params)
    jr = chain_jacobian(params, standoff)
    return ChainResult(
        vehicle_T_laser=v2l,
        cov_laser=np.asarray(cov_v2l, dtype=float),
        laser_T_pallet=l2p,
        cov_identification=np.asarray(cov_l2p, dtype=float),
        vehicle_T_pallet=Pose2.from_array(chain_pose(params, 0.0)),
        cov_pallet=propagate(jp, C),
        reference=Pose2.from_array(chain_pose(params, standoff)),
        cov_reference=propagate(jr, C),  # C* = J C Jᵀ (§6.3)
        jacobian=jr,
        input_cov=C,
        standoff=float(standoff),
    )


# ------------------------------------------------------------------ batched SE(2) helpers


def compose_batch(a: ArrayLike, b: ArrayLike) -> Array:
    """Row-wise a ⊕ b for (N, 3) pose arrays (either may be a single (3,) pose)."""
    a = np.atleast_2d(np.asarray(a, dtype=float))
    b = np.atleast_2d(np.asarray(b, dtype=float))
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    out = np.empty((max(len(a), len(b)), 3))
    out[:, 0] = a[:, 0] + c * b[:, 0] - s * b[:, 1]
    out[:, 1] = a[:, 1] + s * b[:, 0] + c * b[:, 1]
    out[:, 2] = wrap_angle(a[:, 2] + b[:, 2])
    return out


def inverse_batch(a: ArrayLike) -> Array:
    a = np.atleast_2d(np.asarray(a, dtype=float))
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    return np.stack(
        [-c * a[:, 0] - s * a[:, 1], s * a[:, 0] - c * a[:, 1], wrap_angle(-a[:, 2])], axis=1
    )


def chain_pose_batch(params: ArrayLike, standoff: float) -> Array:
    """Vectorised :func:`chain_pose` for (N, 6) inputs (Monte Carlo)."""
    p = np.atleast_2d(np.asarray(params, dtype=float))
    v2p = compose_batch(p[:, :3], p[:, 3:])
    return compose_batch(v2p, np.array([-standoff, 0.0, 0.0]))
