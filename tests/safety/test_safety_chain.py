"""Measurement chain (eq. 6.3–6.10): Jacobians against numerical ones, covariance honesty."""

from __future__ import annotations

import numpy as np
import pytest

from forksight.geometry import Pose2, compose2_jacobians
from forksight.uncertainty import nees_consistent, numerical_jacobian
from services.safety.chain import (
    chain_jacobian,
    chain_pose,
    chain_pose_batch,
    compose_batch,
    inverse_batch,
    measurement_chain,
    pallet_jacobian,
)


@pytest.mark.parametrize("seed", range(5))
def test_chain_jacobian_matches_numerical(seed):
    rng = np.random.default_rng(seed)
    params = np.r_[
        rng.normal(0, 0.2, 2),
        rng.uniform(-np.pi, np.pi),
        rng.uniform(1, 5),
        rng.uniform(-1, 1),
        rng.uniform(-0.5, 0.5),
    ]
    standoff = rng.uniform(1.0, 2.0)
    J = chain_jacobian(params, standoff)
    Jn = numerical_jacobian(lambda p: chain_pose(p, standoff), params, 1e-6, angle_outputs=[2])
    np.testing.assert_allclose(J, Jn, atol=1e-7)


def test_eq_6_8_is_the_pose_composition_jacobian():
    v2l, l2p = Pose2(0.05, -0.02, 0.03), Pose2(3.0, 0.4, -0.1)
    ja, jb = compose2_jacobians(v2l, l2p)
    np.testing.assert_allclose(
        pallet_jacobian(np.r_[v2l.as_array(), l2p.as_array()]), np.hstack([ja, jb]), atol=1e-12
    )


def test_reference_pose_is_standoff_in_front_of_the_face():
    ch = measurement_chain(
        [0.05, 0.0, 0.0], np.eye(3) * 1e-6, [3.0, 0.5, 0.3], np.eye(3) * 1e-6, 1.25
    )
    back = ch.vehicle_T_pallet.inverse().compose(ch.reference)
    np.testing.assert_allclose(back.as_array(), [-1.25, 0.0, 0.0], atol=1e-12)
    batch = chain_pose_batch(np.array([[0.05, 0, 0, 3.0, 0.5, 0.3]] * 2), 1.25)
    np.testing.assert_allclose(batch[0], ch.reference.as_array(), atol=1e-12)
    a = np.array([[0.3, -0.2, 2.0]])
    np.testing.assert_allclose(compose_batch(a, inverse_batch(a)), [[0, 0, 0]], atol=1e-12)


@pytest.mark.parametrize("distance,sig_cal_deg", [(2.0, 0.1), (5.0, 1.0)])
def test_reference_covariance_is_honest(distance, sig_cal_deg):
    """Inputs drawn from the 6×6 covariance, pushed through the exact chain: NEES of the
    reference pose (vehicle frame and reference axes) lies in its χ² band."""
    rng = np.random.default_rng(42)
    c_v2l = np.diag([0.003**2, 0.003**2, np.deg2rad(sig_cal_deg) ** 2])
    c_l2p = np.diag([0.008**2, 0.006**2, np.deg2rad(0.5) ** 2])
    v2l, l2p = np.array([0.05, 0.01, 0.02]), np.array([distance, 0.3, 0.1])
    ch = measurement_chain(v2l, c_v2l, l2p, c_l2p, 1.25)
    n = 2000
    eps = rng.multivariate_normal(np.zeros(6), ch.input_cov, size=n)
    est = chain_pose_batch(np.r_[v2l, l2p] + eps, 1.25)
    err = est - ch.reference.as_array()
    err[:, 2] = np.angle(np.exp(1j * err[:, 2]))
    ok, m, band = nees_consistent(err, np.broadcast_to(ch.cov_reference, (n, 3, 3)))
    assert ok, (m, band)
    # local axes: e = r⁻¹ ⊕ r̂
    e = compose_batch(inverse_batch(ch.reference.as_array()), est)
    ok, m, band = nees_consistent(e, np.broadcast_to(ch.cov_reference_local, (n, 3, 3)))
    assert ok, (m, band)
