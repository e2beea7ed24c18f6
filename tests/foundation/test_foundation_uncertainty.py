"""Uncertainty toolkit: propagation vs Monte Carlo, χ² ellipses, Mahalanobis, NEES."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from forksight.geometry import Pose2, compose2_jacobians
from forksight.uncertainty import (
    block_diag,
    chi2_k2,
    ellipse_axes,
    ellipse_points,
    ellipsoid_points,
    is_covariance,
    mahalanobis,
    mahalanobis2,
    mahalanobis2_batch,
    nees,
    nees_band,
    nees_consistent,
    numerical_jacobian,
    polar_to_cartesian,
    polar_to_cartesian_cov,
    prob_within,
    propagate,
)


def _spd(rng, d):
    a = rng.normal(size=(d, d))
    return a @ a.T + 0.1 * np.eye(d)


def test_polar_to_cartesian_cov_jacobian_and_monte_carlo():
    """eq. 3.4–3.8: analytic C_p equals J diag(σρ², σφ²) Jᵀ and the sample covariance."""
    rng = np.random.default_rng(0)
    rho, phi, sr, sp = 3.0, 0.7, 0.01, np.deg2rad(0.5)
    C = polar_to_cartesian_cov(rho, phi, sr, sp)
    J = numerical_jacobian(lambda v: polar_to_cartesian(v[0], v[1]), [rho, phi])
    np.testing.assert_allclose(C, propagate(J, np.diag([sr**2, sp**2])), rtol=1e-6, atol=1e-12)
    n = 200_000
    pts = polar_to_cartesian(rho + rng.normal(0, sr, n), phi + rng.normal(0, sp, n))
    S = np.cov(pts.T)
    np.testing.assert_allclose(S, C, rtol=0.03, atol=2e-7)
    batch = polar_to_cartesian_cov(np.array([1.0, 2.0]), np.array([0.1, -0.2]), sr, sp)
    assert batch.shape == (2, 2, 2) and all(is_covariance(c) for c in batch)


def test_propagate_pose_composition_vs_monte_carlo():
    """C* = J C Jᵀ for a ⊕ b matches Monte Carlo when the noise is small (first order)."""
    rng = np.random.default_rng(1)
    a, b = Pose2(1.0, -0.5, 0.8), Pose2(2.0, 0.4, -0.3)
    Ca = np.diag([1e-4, 2e-4, np.deg2rad(0.3) ** 2])
    Cb = _spd(rng, 3) * 1e-5
    ja, jb = compose2_jacobians(a, b)
    C = propagate(np.hstack([ja, jb]), block_diag(Ca, Cb))
    n = 100_000
    da = rng.multivariate_normal(np.zeros(3), Ca, n)
    db = rng.multivariate_normal(np.zeros(3), Cb, n)
    out = np.array(
        [
            Pose2.from_array(a.as_array() + u)
            .compose(Pose2.from_array(b.as_array() + w))
            .as_array()
            for u, w in zip(da[:20000], db[:20000], strict=True)
        ]
    )
    S = np.cov(out.T)
    np.testing.assert_allclose(S, C, rtol=0.06, atol=1e-8)
    assert np.allclose(C, C.T)


def test_block_diag_and_is_covariance():
    B = block_diag(np.eye(2), 3.0, np.array([[2.0]]))
    assert B.shape == (4, 4) and B[2, 2] == 3.0 and B[0, 2] == 0.0
    assert is_covariance(np.eye(3))
    assert not is_covariance(np.array([[1.0, 0.5], [0.0, 1.0]]))  # asymmetric
    assert not is_covariance(np.diag([1.0, -0.1]))  # indefinite
    assert not is_covariance(np.array([[np.nan, 0], [0, 1.0]]))
    assert not is_covariance(np.ones(3))


def test_mahalanobis_variants_agree():
    rng = np.random.default_rng(2)
    C = _spd(rng, 3)
    E = rng.normal(size=(10, 3))
    ref = np.array([e @ np.linalg.inv(C) @ e for e in E])
    np.testing.assert_allclose([mahalanobis2(e, C) for e in E], ref, rtol=1e-10)
    np.testing.assert_allclose(mahalanobis2_batch(E, C), ref, rtol=1e-10)
    np.testing.assert_allclose(
        mahalanobis2_batch(E, np.broadcast_to(C, (10, 3, 3))), ref, rtol=1e-10
    )
    assert mahalanobis(E[0], C) == pytest.approx(np.sqrt(ref[0]))


@pytest.mark.parametrize("p", [0.5, 0.9, 0.95, 0.99])
def test_chi2_and_eq_6_12(p):
    k2 = chi2_k2(p, 2)
    assert prob_within(k2, 2) == pytest.approx(p)
    assert prob_within(k2, 2) == pytest.approx(1 - np.exp(-k2 / 2))  # eq. 6.12
    assert prob_within(chi2_k2(p, 3), 3) == pytest.approx(p)


@pytest.mark.parametrize("p", [0.5, 0.95])
def test_ellipse_contains_p_of_samples(p):
    rng = np.random.default_rng(3)
    C = np.array([[0.04, 0.015], [0.015, 0.01]])
    m = np.array([1.0, -2.0])
    n = 40_000
    x = rng.multivariate_normal(m, C, n)
    inside = mahalanobis2_batch(x - m, C) <= chi2_k2(p, 2)
    # binomial 5σ band around p
    assert abs(inside.mean() - p) < 5 * np.sqrt(p * (1 - p) / n)
    pts = ellipse_points(m, C, p)
    np.testing.assert_allclose(mahalanobis2_batch(pts - m, C), chi2_k2(p, 2), rtol=1e-9)
    major, minor, ang = ellipse_axes(C, p)
    w = np.linalg.eigvalsh(C)
    k = np.sqrt(chi2_k2(p, 2))
    assert major == pytest.approx(k * np.sqrt(w[1])) and minor == pytest.approx(k * np.sqrt(w[0]))
    tip = m + major * np.array([np.cos(ang), np.sin(ang)])
    assert mahalanobis2(tip - m, C) == pytest.approx(k**2)
    # the major axis is the farthest boundary point from the centre
    assert np.linalg.norm(pts - m, axis=1).max() == pytest.approx(major, rel=1e-2)


def test_ellipsoid_points_on_surface():
    rng = np.random.default_rng(4)
    C = _spd(rng, 3)
    m = np.array([0.5, 1.0, -1.0])
    pts = ellipsoid_points(m, C, 0.9).reshape(-1, 3)
    np.testing.assert_allclose(mahalanobis2_batch(pts - m, C), chi2_k2(0.9, 3), rtol=1e-8)


def test_nees_band_coverage_and_detects_bad_covariances():
    """An honest covariance passes the 95 % band ≈ 95 % of the time; a 2× over- or
    under-confident one fails nearly always."""
    rng = np.random.default_rng(5)
    C = np.array([[0.02, 0.005, 0.0], [0.005, 0.01, 0.0], [0.0, 0.0, 0.001]])
    trials, n = 400, 50
    ok = 0
    for _ in range(trials):
        e = rng.multivariate_normal(np.zeros(3), C, n)
        good, mean, band = nees_consistent(e, C)
        ok += good
        assert band[0] < 3.0 < band[1]
    frac = ok / trials
    assert abs(frac - 0.95) < 5 * np.sqrt(0.95 * 0.05 / trials)
    e = rng.multivariate_normal(np.zeros(3), C, 200)
    assert not nees_consistent(e, C / 2)[0]
    assert not nees_consistent(e, C * 2)[0]
    lo, hi = nees_band(200, 3)
    assert lo == pytest.approx(stats.chi2.ppf(0.025, 600) / 200)
    assert hi == pytest.approx(stats.chi2.ppf(0.975, 600) / 200)
    assert nees(e, C).shape == (200,)


def test_numerical_jacobian_wraps_angle_outputs():
    # an output crossing ±π must not show a 2π/eps spike when flagged as an angle
    f = lambda v: np.array([np.arctan2(np.sin(v[0]), np.cos(v[0]))])  # noqa: E731
    j = numerical_jacobian(f, [np.pi], 1e-6, angle_outputs=[0])
    assert j[0, 0] == pytest.approx(1.0, abs=1e-6)
    j_raw = numerical_jacobian(f, [np.pi], 1e-6)
    assert abs(j_raw[0, 0]) > 1e3
