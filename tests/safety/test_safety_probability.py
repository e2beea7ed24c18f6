"""Inscribed ellipse (eq. 6.11–6.13) and P against the Monte-Carlo verifier."""

from __future__ import annotations

import numpy as np
import pytest

from forksight.profiles import fork_profile, pallet_profile
from services.safety.chain import measurement_chain
from services.safety.montecarlo import (
    mc_safe_probability_chain,
    mc_safe_probability_local,
    rects_hit_boxes,
)
from services.safety.probability import (
    inscribed_k,
    inscribed_k_3d,
    p_from_k,
    safety_probability,
    tangent_k_line,
)
from services.safety.region import AdmissibleRegion

PAL, FORK = pallet_profile("epal"), fork_profile("default")


def test_eq_6_13_tangent_matches_whitened_distance():
    rng = np.random.default_rng(3)
    for _ in range(20):
        a, b, phi = rng.uniform(0.5, 2), rng.uniform(0.5, 2), rng.uniform(-np.pi, np.pi)
        m, q = rng.uniform(-2, 2), rng.uniform(0.5, 3)
        R = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
        C = R @ np.diag([a * a, b * b]) @ R.T
        # a huge polygon whose only nearby edge is the line v = m u + q
        u = np.array([-1e4, 1e4])
        big = np.array([[1e4, m * 1e4 + q], [-1e4, -m * 1e4 + q], [-1e4, -1e5], [1e4, -1e5]])
        k_line = tangent_k_line(a, b, phi, m, q)
        assert k_line == pytest.approx(inscribed_k(big, C), rel=1e-6), u
        # tangency: the k-ellipse touches the line, a slightly larger one crosses it
        t = np.linspace(0, 2 * np.pi, 20000)
        ell = (np.stack([np.cos(t), np.sin(t)], 1) * k_line) @ np.linalg.cholesky(C).T
        gap = ell[:, 1] - (m * ell[:, 0] + q)
        assert gap.max() == pytest.approx(0.0, abs=1e-4 * k_line)


def test_inscribed_k_basic_cases():
    sq = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)
    assert inscribed_k(sq, np.eye(2)) == pytest.approx(1.0)
    assert inscribed_k(sq, np.diag([4.0, 1.0])) == pytest.approx(0.5)
    assert inscribed_k(sq, np.eye(2), center=(3.0, 0.0)) == 0.0
    assert p_from_k(np.sqrt(5.99)) == pytest.approx(0.95, abs=1e-3)  # Table 6.1


def test_sat_rectangles():
    sq = np.array([[[0, 0], [1, 0], [1, 1], [0, 1]]], float)
    boxes = np.array([[0.5, 0.5, 2, 2], [1.01, 0, 2, 1], [-1, -1, -0.01, 2]])
    np.testing.assert_array_equal(rects_hit_boxes(sq, boxes)[0], [True, False, False])
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    diamond = sq @ np.array([[c, s], [-s, c]]) + np.array([1.5, -0.4])
    # rotated square: its AABB overlaps the box, the square itself does not
    assert not rects_hit_boxes(diamond, np.array([[2.05, 0.65, 3, 2]]))[0, 0]


@pytest.fixture(scope="module")
def region():
    return AdmissibleRegion(PAL, FORK, 1.25)


@pytest.mark.parametrize(
    "distance,sig_cal_deg,sig_id",
    [
        (2.0, 0.1, (0.005, 0.3)),
        (4.0, 0.2, (0.008, 0.5)),
        (5.0, 0.5, (0.01, 0.6)),
    ],
)
def test_p_never_exceeds_monte_carlo(region, distance, sig_cal_deg, sig_id):
    c_v2l = np.diag([0.003**2, 0.003**2, np.deg2rad(sig_cal_deg) ** 2])
    c_l2p = np.diag([sig_id[0] ** 2, sig_id[0] ** 2, np.deg2rad(sig_id[1]) ** 2])
    l2p = [distance, 0.2, 0.1]
    ch = measurement_chain([0.05, 0, 0], c_v2l, l2p, c_l2p, 1.25)
    s = safety_probability(region, ch.cov_reference_local, with_3d=True)
    mc = mc_safe_probability_chain(
        np.r_[0.05, 0, 0, l2p], ch.input_cov, PAL, FORK, 1.25, n=20000, seed=1
    )
    mcl = mc_safe_probability_local(ch.cov_reference_local, PAL, FORK, 1.25, n=20000, seed=2)
    for p in (mc, mcl):
        assert s.p_safe <= p.p_safe + 0.005 + 3 * p.std
    assert s.p3 <= mc.p_safe + 0.005 + 3 * mc.std
    assert 0.0 < s.p_safe < 1.0
    # the bound is informative: misses at most a factor ~10 of the impact probability
    assert 1 - s.p_safe < 10 * (1 - mc.p_safe) + 0.02


def test_bigger_covariance_lowers_p(region):
    C = np.diag([1e-4, 1e-4, np.deg2rad(0.3) ** 2])
    ps = [safety_probability(region, C * f).p_safe for f in (0.5, 1, 2, 4)]
    assert all(a > b for a, b in zip(ps, ps[1:], strict=False))


def test_3d_ellipsoid_is_inscribed(region):
    """Points of the k3-ellipsoid surface are admissible; a 5 % larger one leaves the volume."""
    C = np.array([[1e-4, 0.0, 0.0], [0.0, 4e-4, -2e-5], [0.0, -2e-5, np.deg2rad(0.6) ** 2]])
    k3 = inscribed_k_3d(region, C)
    assert k3 > 0.5
    rng = np.random.default_rng(0)
    u = rng.normal(size=(40000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    surf = u @ np.linalg.cholesky(C).T
    inside = region.contains(*(0.999 * k3 * surf).T)
    assert inside.all()
    assert not region.contains(*(1.05 * k3 * surf).T).all()
    assert p_from_k(k3, 3) < p_from_k(k3, 2)
